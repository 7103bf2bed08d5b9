"""The SMuCo agent: the representation model of model.py co-trained with SAC on z.

Each update follows Algorithm 1 (lines 12-15): sample B sequences of T steps from the
replay, make V views of every observation, take one step on the encoder, decoders and
prior with L = L_REC + L_LL + L_TC (Eq. 8), then one critic step, one actor and
temperature step and a soft target update, all on the representations of the same
sequences. Acting runs one step at a time: V views of the current observation, the joint
posterior, the policy. Every reading of an ambiguous point is argued in docs/smuco.md.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
import torch

from algorithms.common.augment import VIEW_GENERATORS, center_crop, make_views
from algorithms.common.replay import Replay
from algorithms.common.sac import (
    Actor,
    DoubleQ,
    actor_loss,
    critic_loss,
    frozen,
    soft_update,
    soft_value,
    td_target,
    temperature_loss,
)
from algorithms.protocol import check_choice, check_positive
from algorithms.smuco.model import Gaussian, SMuCoModel, ll_loss, rec_loss, tc_loss

VIEWS_OVER_TIME = ("held", "fresh")
ACT_VIEWS = ("random", "center")
PRIOR_EXPERTS = ("none", "standard_normal")
SAC_INPUTS = ("sample", "mean")
SAC_TRANSITIONS = ("all", "one")
SAC_VIEWS = ("act", "train")


@dataclass(frozen=True)
class SMuCoConfig:
    """Defaults: the SMuCo paper (Table 1, Appendix A.2, Section 4.1) where it gives a value;
    every other field says where its value comes from."""

    # -- views (Section 4.1, Figure 6)
    render_size: int = 76
    """Rendered image size in pixels. Our choice (docs/smuco.md): RAD's crop ratio
    (84 of 100) around the 64-px view, 64 / 76 = 0.84."""
    view_size: int = 64
    """Side of each view in pixels (Figure 6e varies 32/64/128/256). 64 is the size at which
    the encoder's last convolution gives 32 x 8 x 8 = 2048 features, the decoder's 2048 of
    Appendix A.2."""
    num_views: int = 10
    """V, views per observation (Table 1)."""
    view_generator: str = "crop"
    """How views are made (Section 4.1: random crops on DMC; Figure 6d: grayscale, rotate,
    color_jitter). With several cameras view v uses camera v mod cams."""
    views_over_time: str = "held"
    """Our choice, docs/smuco.md: 'held' draws each view's transform once per sequence (a
    view is a virtual camera); 'fresh' draws it anew at every step."""
    act_views: str = "center"
    """Our choice, docs/smuco.md: views when acting and evaluating. 'center' uses the centre
    window of camera v mod cams for every view (as RAD evaluates on the centre crop);
    'random' uses the training generator, drawn anew at every step."""
    frame_stack: int = 3
    """Frames stacked per view. Our choice: the paper does not say; 3 as RAD and DrQ, whose
    DMC settings the paper follows."""
    # -- the objective (Section 3.3, Figure 5a)
    seq_len: int = 10
    """T, steps per sequence sampled from the replay (Table 1)."""
    use_rec: bool = True
    """Whether L_REC (Eq. 9) is in the loss of Eq. 8."""
    use_ll: bool = True
    """Whether L_LL (Eq. 10) is in the loss of Eq. 8."""
    use_tc: bool = True
    """Whether L_TC (Eq. 11) is in the loss of Eq. 8."""
    learn_decoder_std: bool = True
    """Our choice, docs/smuco.md: each view's likelihood standard deviation is part of psi,
    fitted to this batch in closed form (sigma^2 = the view's mean squared error, a
    calibrated decoder). False fixes it at decoder_std, as PlaNet and Dreamer fix it at 1."""
    decoder_std: float = 1.0
    """The fixed likelihood standard deviation per pixel (on x/255 - 0.5) when
    learn_decoder_std is False. Our choice: the paper assumes Gaussians (Lemma A.3) without
    a value."""
    min_var: float = 1e-4
    """Floor on every variance of encoder experts and prior. Our choice."""
    prior_expert: str = "none"
    """Our choice, docs/smuco.md: 'none' fuses the V view experts only, as Figure 3 draws it
    (and MVTCAE does); 'standard_normal' adds N(0, I) as one more expert (MVAE)."""
    # -- networks (Appendix A.2)
    latent_dim: int = 64
    """Representation dimension (Table 1)."""
    encoder_fc_dim: int = 2048
    """Width of the encoder's fully connected layer (Appendix A.2)."""
    num_filters: int = 32
    """Channels of every convolution and transposed convolution (Appendix A.2)."""
    hidden_dim: int = 256
    """Hidden units of the actor and critic MLPs, two hidden layers (Appendix A.2)."""
    prior_hidden_dim: int = 256
    """Hidden units of the prior r_phi's MLP, two hidden layers. Our choice: as actor and
    critic."""
    # -- optimisation (Table 1)
    batch_size: int = 256
    """Sequences per update (Table 1)."""
    lr: float = 1e-3
    """Adam learning rate of every network and the temperature (Table 1)."""
    discount: float = 0.99
    """Discount gamma (Table 1)."""
    # -- SAC on z (Algorithm 1, lines 13-15; Appendix A.2: "the common implementation of SAC")
    init_temperature: float = 0.1
    """Initial entropy temperature alpha. Our choice: the pixel-SAC value of RAD and DrQ."""
    critic_tau: float = 0.005
    """Soft update rate of the target Q networks (Haarnoja et al., 2018)."""
    log_std_min: float = -10.0
    """Lower bound of the policy's log standard deviation (as the other agents here)."""
    log_std_max: float = 2.0
    """Upper bound of the policy's log standard deviation (as the other agents here)."""
    sac_input: str = "sample"
    """What SAC reads: a 'sample' of the joint posterior (Algorithm 1, lines 2 and 9:
    z ~ p_phi(. | o)) or its 'mean'. Evaluation always reads the mean."""
    sac_transitions: str = "all"
    """Our choice, docs/smuco.md: 'all' trains SAC on every transition of the B sampled
    sequences (B * T); 'one' on one transition drawn from each sequence (B, whatever T)."""
    sac_views: str = "act"
    """Our choice, docs/smuco.md: the views whose representation SAC trains on. 'act': the
    views the agent acts with (act_views), as Algorithm 1 (lines 9-10) stores the z it acted
    on; 'train': the views of Eq. 8's update (held random crops), the same z as line 12's."""
    critic_trains_encoder: bool = False
    """Whether the critic's gradient also trains the encoders. Algorithm 1 trains the
    encoder on Eq. 8 only (line 12) and the Q networks on L_Q (line 13), so False here; the
    `cpu` preset sets True, Section 3's co-training reading (docs/smuco.md)."""
    # -- replay and loop
    replay_capacity: int = 100_000
    """Transitions kept in the replay. Our choice: as RAD and DrQ."""
    seed_steps: int = 1000
    """Agent steps of uniform random actions before the first update. Our choice: as RAD
    and DrQ."""

    def __post_init__(self) -> None:
        check_positive(
            self,
            "render_size",
            "view_size",
            "num_views",
            "frame_stack",
            "seq_len",
            "decoder_std",
            "min_var",
            "latent_dim",
            "encoder_fc_dim",
            "num_filters",
            "hidden_dim",
            "prior_hidden_dim",
            "batch_size",
            "lr",
            "init_temperature",
            "critic_tau",
            "replay_capacity",
        )
        if not (self.use_rec or self.use_ll or self.use_tc):
            raise ValueError(
                "use_rec, use_ll and use_tc are all False: Eq. 8 needs at least one loss term"
            )
        if self.view_size > self.render_size:
            raise ValueError(
                f"view_size={self.view_size} must not exceed render_size={self.render_size}"
            )
        if not 0.0 < self.discount <= 1.0:
            raise ValueError(f"discount={self.discount} must lie in (0, 1]")
        if not 0.0 < self.critic_tau <= 1.0:
            raise ValueError(f"critic_tau={self.critic_tau} must lie in (0, 1]")
        if self.seed_steps < 0:
            raise ValueError(f"seed_steps={self.seed_steps} must be >= 0")
        check_choice(self, "view_generator", VIEW_GENERATORS)
        check_choice(self, "views_over_time", VIEWS_OVER_TIME)
        check_choice(self, "act_views", ACT_VIEWS)
        check_choice(self, "prior_expert", PRIOR_EXPERTS)
        check_choice(self, "sac_input", SAC_INPUTS)
        check_choice(self, "sac_transitions", SAC_TRANSITIONS)
        check_choice(self, "sac_views", SAC_VIEWS)


# Presets: the paper's settings are the defaults. `cpu` keeps the paper's networks and
# shrinks views, V, T and batch so that 50k frames of cartpole-swingup took 18-20 minutes
# on one CPU thread of the first development machine, with sac_views=train and no critic
# gradient into the encoders; the critic's gradient adds 30-50% per update (measured,
# docs/benchmarks.md), and a 300k-frame run takes hours. `cpu` lets the critic train the
# encoders (Section 3's co-training reading, docs/smuco.md): at its scale SAC does not learn
# from z shaped by Eq. 8 alone. `debug` shrinks every network and finishes in seconds.
PRESETS: dict[str, dict] = {
    "paper": {},
    "cpu": {
        "render_size": 40,
        "view_size": 32,
        "num_views": 2,
        "seq_len": 2,
        "batch_size": 32,
        "seed_steps": 250,
        "critic_trains_encoder": True,
    },
    "debug": {
        "render_size": 20,
        "view_size": 16,
        "num_views": 2,
        "seq_len": 2,
        "batch_size": 4,
        "latent_dim": 8,
        "encoder_fc_dim": 32,
        "num_filters": 8,
        "hidden_dim": 32,
        "prior_hidden_dim": 32,
        "seed_steps": 50,
    },
}
TASK_OVERRIDES: dict[str, dict] = {}


class SMuCoAgent:
    def __init__(
        self, cfg: SMuCoConfig, obs_shape: tuple[int, ...], action_dim: int, device: torch.device
    ) -> None:
        assert len(obs_shape) == 4, f"obs_shape: expected (cams, 3S, H, W), got {obs_shape}"
        self.cfg = cfg
        self.device = device
        channels = obs_shape[1]
        self.model = SMuCoModel(
            (channels, cfg.view_size, cfg.view_size),
            cfg.num_views,
            action_dim,
            latent_dim=cfg.latent_dim,
            fc_dim=cfg.encoder_fc_dim,
            num_filters=cfg.num_filters,
            prior_hidden_dim=cfg.prior_hidden_dim,
            min_var=cfg.min_var,
            prior_expert=cfg.prior_expert == "standard_normal",
        ).to(device)
        self.actor = Actor(
            cfg.latent_dim, action_dim, cfg.hidden_dim, (cfg.log_std_min, cfg.log_std_max)
        ).to(device)
        self.critic = DoubleQ(cfg.latent_dim, action_dim, cfg.hidden_dim).to(device)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = torch.tensor(
            math.log(cfg.init_temperature), device=device, requires_grad=True
        )
        self.target_entropy = -float(action_dim)

        self.model_opt = torch.optim.Adam(self.model.parameters(), lr=cfg.lr)
        critic_params = list(self.critic.parameters())
        if cfg.critic_trains_encoder:  # the encoders join the critic's optimizer (SAC-AE)
            critic_params += list(self.model.encoders.parameters())
        self.critic_opt = torch.optim.Adam(critic_params, lr=cfg.lr)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.lr)
        self.optimizers = {
            "model": self.model_opt,
            "critic": self.critic_opt,
            "actor": self.actor_opt,
            "alpha": self.alpha_opt,
        }
        terms = [
            name
            for name, on in (("rec", cfg.use_rec), ("ll", cfg.use_ll), ("tc", cfg.use_tc))
            if on
        ]
        self.metrics: tuple[str, ...] = (
            "rep_loss",
            *(f"{t}_loss" for t in terms),
            "post_std",
            *(("decoder_std",) if cfg.use_ll else ()),
            "critic_loss",
            "q",
            "target_q",
            "actor_loss",
            "alpha_loss",
            "alpha",
            "entropy",
        )

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp()

    # -- views
    def sequence_views(self, obs: torch.Tensor) -> torch.Tensor:
        """V views of every step: (B, T+1, cams, 3S, H, W) uint8 -> (B, T+1, V, 3S, s, s)."""
        cfg = self.cfg
        assert obs.ndim == 6, f"obs: expected (B, T+1, cams, 3S, H, W), got {tuple(obs.shape)}"
        b, steps, cams, c, h, w = obs.shape
        if cfg.views_over_time == "fresh":
            views = make_views(
                obs.reshape(b * steps, cams, c, h, w),
                cfg.num_views,
                cfg.view_generator,
                cfg.view_size,
            )
            return views.reshape(b, steps, cfg.num_views, c, cfg.view_size, cfg.view_size)
        # 'held': time goes into the channels, so one draw per view covers the whole sequence.
        per_seq = obs.permute(0, 2, 1, 3, 4, 5).reshape(b, cams, steps * c, h, w)
        views = make_views(per_seq, cfg.num_views, cfg.view_generator, cfg.view_size)
        views = views.reshape(b, cfg.num_views, steps, c, cfg.view_size, cfg.view_size)
        return views.transpose(1, 2)

    def acting_views(self, obs: torch.Tensor) -> torch.Tensor:
        """V views of observations as the agent acts on them: (N, cams, 3S, H, W) uint8 ->
        (N, V, 3S, s, s); random ones are drawn anew for every observation."""
        cfg = self.cfg
        assert obs.ndim == 5, f"obs: expected (N, cams, 3S, H, W), got {tuple(obs.shape)}"
        if cfg.act_views == "random":
            return make_views(obs, cfg.num_views, cfg.view_generator, cfg.view_size)
        cams = torch.arange(cfg.num_views, device=obs.device) % obs.shape[1]
        return center_crop(obs[:, cams].float(), cfg.view_size)

    # -- acting
    @torch.no_grad()
    def act(self, obs: np.ndarray, *, sample: bool) -> np.ndarray:
        x = torch.as_tensor(obs, device=self.device)[None]
        post = self.model.posterior(self.acting_views(x))
        z = post.rsample() if sample and self.cfg.sac_input == "sample" else post.mean
        action, _, mean = self.actor.sample(z)
        return (action if sample else mean)[0].cpu().numpy()

    @torch.no_grad()
    def features(self, obs: np.ndarray) -> torch.Tensor:
        """z: the mean of the joint posterior on the views the agent acts with (act_views),
        (B, latent_dim). SAC reads this z when evaluating, and trains on it with
        sac_views='act' and sac_input='mean' (on samples of this posterior with 'sample').
        With act_views='random' the views, and so z, are drawn anew at every call."""
        x = torch.as_tensor(obs, device=self.device)
        return self.model.posterior(self.acting_views(x)).mean

    # -- learning
    def update(self, replay: Replay, step: int) -> dict[str, float]:
        cfg = self.cfg
        batch = replay.sample_sequences(cfg.batch_size, cfg.seq_len, self.device)
        obs = torch.as_tensor(batch["obs"], device=self.device)
        action = torch.as_tensor(batch["action"], device=self.device)  # (B, T, A)
        reward = torch.as_tensor(batch["reward"], device=self.device)  # (B, T)
        discount = torch.as_tensor(batch["discount"], device=self.device)  # (B, T)
        views = self.sequence_views(obs)  # (B, T+1, V, 3S, s, s)

        # Algorithm 1, line 12: the encoder, decoders and prior on Eq. 8.
        metrics, post, z = self.update_representation(views, action)
        # SAC reads the representations of this update's sequences, recomputed from the
        # replay's frames by the current encoder (Algorithm 1 stores z; docs/smuco.md): of
        # the views the agent acts with, or of the training views just used.
        if cfg.sac_views == "act":
            b, steps = obs.shape[:2]
            views = self.acting_views(obs.flatten(0, 1)).unflatten(0, (b, steps))
            with torch.no_grad():
                post = self.model.posterior(views.flatten(0, 1)).unflatten(0, (b, steps))
                z = post.rsample() if cfg.sac_input == "sample" else post.mean
        h = z if cfg.sac_input == "sample" else post.mean  # (B, T+1, D)
        pick = self.sac_steps(action.shape[0], action.shape[1])
        transitions = (h[:, :-1], action, reward, discount, h[:, 1:])
        h_obs, act, rew, disc, h_next = (x[pick].detach() for x in transitions)
        # Algorithm 1, lines 13-15.
        metrics |= self.update_critic(h_obs, act, rew, disc, h_next, views, pick)
        metrics |= self.update_actor_and_temperature(h_obs)
        soft_update(self.critic, self.target_critic, cfg.critic_tau)
        return metrics

    def sac_steps(self, b: int, t: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(sequence, step) indices of the transitions SAC trains on, flat over the batch."""
        rows = torch.arange(b, device=self.device)
        if self.cfg.sac_transitions == "one":
            return rows, torch.randint(0, t, (b,), device=self.device)
        steps = torch.arange(t, device=self.device)
        return rows.repeat_interleave(t), steps.repeat(b)

    def update_representation(
        self, views: torch.Tensor, action: torch.Tensor
    ) -> tuple[dict[str, float], Gaussian, torch.Tensor]:
        """One step on L = L_REC + L_LL + L_TC (Eq. 8), the terms switched on only.

        Returns the metrics, the joint posteriors of steps 0..T and their samples, both
        (B, T+1, D) and still attached to the graph of this step.
        """
        cfg, model = self.cfg, self.model
        b, steps = views.shape[:2]
        post = model.posterior(views.flatten(0, 1)).unflatten(0, (b, steps))
        z = post.rsample()  # (B, T+1, D): reparameterized samples of q(z_t | o_t)
        terms: dict[str, torch.Tensor] = {}
        if cfg.use_rec:  # Eq. 9, on the posteriors of steps 0..T-1
            terms["rec_loss"] = rec_loss(post[:, :-1], cfg.num_views)
        if cfg.use_ll:  # Eq. 10, on steps 1..T
            recon = model.decode(z[:, 1:].flatten(0, 1)).unflatten(0, (b, steps - 1))
            target = views[:, 1:] / 255.0 - 0.5
            std = None if cfg.learn_decoder_std else cfg.decoder_std
            terms["ll_loss"], sigma = ll_loss(recon, target, std)
        if cfg.use_tc:  # Eq. 11, on steps 1..T
            prior = model.prior(z[:, :-1], action)
            terms["tc_loss"] = tc_loss(post[:, 1:], prior)
        loss = sum(terms.values())
        self.model_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.model_opt.step()
        metrics = {k: v.detach() for k, v in terms.items()}
        metrics["rep_loss"] = loss.detach()
        metrics["post_std"] = post.var.sqrt().mean().detach()
        if cfg.use_ll:
            metrics["decoder_std"] = sigma.mean().detach()
        return metrics, post, z

    def update_critic(
        self,
        h_obs: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        discount: torch.Tensor,
        h_next: torch.Tensor,
        views: torch.Tensor,
        pick: tuple[torch.Tensor, torch.Tensor],
    ) -> dict[str, float]:
        """Algorithm 1, line 13: the clipped double-Q TD loss on (z_t, a_t, r_t, z_{t+1})."""
        cfg = self.cfg
        with torch.no_grad():
            next_action, log_pi, _ = self.actor.sample(h_next)
            q1, q2 = self.target_critic(h_next, next_action)
            next_v = soft_value(q1, q2, log_pi, self.alpha)
            target_q = td_target(reward[:, None], discount[:, None], cfg.discount, next_v)
        if cfg.critic_trains_encoder:  # re-encode with gradient, after the encoder's step
            post = self.model.posterior(views[pick[0], pick[1]])
            h_obs = post.rsample() if cfg.sac_input == "sample" else post.mean
        q1, q2 = self.critic(h_obs, action)
        loss = critic_loss(q1, q2, target_q)
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_opt.step()
        return {
            "critic_loss": loss.detach(),
            "q": q1.mean().detach(),
            "target_q": target_q.mean().detach(),
        }

    def update_actor_and_temperature(self, h_obs: torch.Tensor) -> dict[str, float]:
        """Algorithm 1, line 14, and SAC's temperature step toward entropy -|A|. The actor
        reads detached z: neither encoder nor critic is trained here."""
        action, log_pi, _ = self.actor.sample(h_obs)
        with frozen(self.critic):
            q1, q2 = self.critic(h_obs, action)
        loss = actor_loss(q1, q2, log_pi, self.alpha.detach())
        self.actor_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.actor_opt.step()
        a_loss = temperature_loss(self.log_alpha, log_pi, self.target_entropy)
        self.alpha_opt.zero_grad(set_to_none=True)
        a_loss.backward()
        self.alpha_opt.step()
        return {
            "actor_loss": loss.detach(),
            "alpha_loss": a_loss.detach(),
            "alpha": self.alpha.detach(),
            "entropy": -log_pi.mean().detach(),
        }

    # -- checkpoints
    def state_dict(self) -> dict:
        return {
            "model": self.model.state_dict(),
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "target_critic": self.target_critic.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "optimizers": {name: opt.state_dict() for name, opt in self.optimizers.items()},
        }

    def load_state_dict(self, state: dict) -> None:
        self.model.load_state_dict(state["model"])
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.target_critic.load_state_dict(state["target_critic"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        for name, opt in self.optimizers.items():
            opt.load_state_dict(state["optimizers"][name])
