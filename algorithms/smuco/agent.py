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
from algorithms.smuco.model import SMuCoModel, cross_view_loss, ll_loss, rec_loss, tc_loss

VIEWS_OVER_TIME = ("held", "fresh")
VIEW_WINDOWS = ("random", "fixed")
PRIOR_EXPERTS = ("none", "standard_normal")
SAC_INPUTS = ("sample", "mean")
SAC_TRANSITIONS = ("all", "one")
LL_INPUTS = ("z", "transition")


@dataclass(frozen=True)
class SMuCoConfig:
    """Defaults: the SMuCo paper (Table 1, Appendix A.2, Section 4.1) where it gives a value,
    and the `default` reading (READINGS) of what it leaves open; every other field says where
    its value comes from."""

    reading: str = "default"
    """The named reading of the method (READINGS) whose settings `harness run --set
    reading=NAME` applies above the preset and below the other --set keys. A label for the
    record: each setting is in its own field, and a config built directly takes its fields
    as given."""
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
    view_windows: str = "random"
    """Our choice, docs/smuco.md: 'random' crops each view's window at random (Section 4.1)
    and acts on the centre windows; 'fixed' gives view v one window for ever (V windows
    around the centre, `fixed_offsets`), for training and acting alike, so no decoder needs
    a crop offset from z and acting fuses the views Eq. 8 trains on. 'fixed' needs
    view_generator='crop'."""
    views_over_time: str = "held"
    """Our choice, docs/smuco.md: 'held' draws each view's transform once per sequence (a
    view is a virtual camera); 'fresh' draws it anew at every step."""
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
    ll_weight: float = 1.0
    """Weight of L_LL in Eq. 8. Our choice: 1, as Eq. 8 writes it; below 1 it gives the KL
    terms more say against the pixels' (docs/smuco.md)."""
    ll_inputs: str = "z"
    """Our choice, docs/smuco.md: what the likelihood q_psi^v reads. 'z' reads z_t alone;
    'transition' reads (z_t, z_{t-1}, a_{t-1}), as Theorem 3.1 writes
    q_psi^v(o_t^v | z_t, z_{t-1}, a_{t-1})."""
    learn_decoder_std: bool = True
    """Our choice, docs/smuco.md: each view's likelihood standard deviation is part of psi,
    fitted to this batch in closed form (sigma^2 = the view's mean squared error, a
    calibrated decoder). False fixes it at decoder_std, as PlaNet and Dreamer fix it at 1."""
    decoder_std: float = 1.0
    """The fixed likelihood standard deviation per pixel (on x/255 - 0.5) when
    learn_decoder_std is False. Our choice: the paper assumes Gaussians (Lemma A.3) without
    a value."""
    cross_view_alpha: float = 0.0
    """alpha of MVTCAE's cross-view term, alpha/V sum_v KL(q(z_t | o_t) || q^v(z_t | o_t^v))
    over steps 1..T, added to Eq. 8 (Hwang et al., 2021; docs/smuco.md). 0, Eq. 8 as the
    paper writes it; MVTCAE also scales its other terms by alpha, which this does not."""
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
    """Sequences per update (Table 1). SAC trains on the B T transitions of these sequences
    with sac_transitions='all' (docs/smuco.md)."""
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
    critic_trains_encoder: bool = True
    """Whether the critic's gradient also trains the encoders: Section 3's co-training
    reading (docs/smuco.md), the `default` reading. Algorithm 1 read literally trains the
    encoder on Eq. 8 only (line 12): the `literal` reading, False."""
    target_encoder: bool = False
    """Whether the target critic reads z from a Polyak copy of the encoders (DrQ's and
    SAC-AE's target encoder) instead of the online ones. Our choice, docs/smuco.md:
    Algorithm 1 has target Q networks only."""
    encoder_tau: float = 0.01
    """Soft update rate of the target encoders, every update (DrQ's tau, Kostrikov et al.,
    2020), when target_encoder is True."""
    critic_crops: int = 0
    """M: the critic's loss is averaged over M random crops of each observation's render per
    view (DrQ's Eq. 4; a crop of the render is DrQ's shift by up to (render - view) / 2 px).
    0: the acting views, not augmented."""
    target_crops: int = 0
    """K: the TD target is averaged over K random crops of the next observation (DrQ's
    Eq. 3). 0: the acting views, not augmented."""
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
            "ll_weight",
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
        for name in ("critic_tau", "encoder_tau"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"{name}={getattr(self, name)} must lie in (0, 1]")
        for name in ("seed_steps", "critic_crops", "target_crops", "cross_view_alpha"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}={getattr(self, name)} must be >= 0")
        check_choice(self, "reading", tuple(READINGS))
        check_choice(self, "view_generator", VIEW_GENERATORS)
        check_choice(self, "view_windows", VIEW_WINDOWS)
        check_choice(self, "views_over_time", VIEWS_OVER_TIME)
        check_choice(self, "prior_expert", PRIOR_EXPERTS)
        check_choice(self, "sac_input", SAC_INPUTS)
        check_choice(self, "sac_transitions", SAC_TRANSITIONS)
        check_choice(self, "ll_inputs", LL_INPUTS)
        if self.view_windows == "fixed" and self.view_generator != "crop":
            raise ValueError(
                f"view_windows='fixed' places crop windows; view_generator="
                f"{self.view_generator!r} transforms the centre window (use view_generator=crop)"
            )


# The readings of the method: each names the settings where it departs from `default`
# (the dataclass's defaults); `harness run --set reading=NAME` applies them, and any other
# --set goes on top. docs/smuco.md argues each; a preset changes only the scale.
READINGS: dict[str, dict] = {
    # Section 3's co-training: the critic's gradient trains the encoders, no target encoder,
    # SAC on the centre views the agent acts on, Eq. 8 as written.
    "default": {},
    # Algorithm 1 read literally: the encoders learn from Eq. 8 alone (line 12).
    "literal": {"critic_trains_encoder": False},
    # DrQ's stabilisers on SAC's side: a target encoder and K = M = 2 crops (Eq. 3-4).
    "drq": {"target_encoder": True, "critic_crops": 2, "target_crops": 2},
    # Fixed windows, one per view: nothing view-specific but the window for z to carry.
    "fixed_views": {"view_windows": "fixed"},
    # MVTCAE's cross-view term at alpha = 0.5.
    "mvtcae": {"cross_view_alpha": 0.5},
    # Theorem 3.1's likelihood q_psi^v(o_t^v | z_t, z_{t-1}, a_{t-1}).
    "transition_ll": {"ll_inputs": "transition"},
}


# Presets change only the scale (views, V, T, batch, networks, seed steps); the method is
# the reading's. `cpu` keeps the paper's networks and shrinks views, V, T and batch so that
# a 100k-frame run of cartpole-swingup takes about an hour on one core (docs/validation.md).
# `debug` shrinks every network and finishes in seconds.
PRESETS: dict[str, dict] = {
    "paper": {},
    "cpu": {
        "render_size": 40,
        "view_size": 32,
        "num_views": 2,
        "seq_len": 2,
        "batch_size": 32,
        "seed_steps": 250,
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


def fixed_offsets(num_views: int, render_size: int, view_size: int) -> list[tuple[int, int]]:
    """(top, left) of each view's window with view_windows='fixed': V points evenly spaced
    on the circle of radius (render - view) / 2 around the centre window, the first to its
    right; V = 1 is the centre window. Every window lies inside the image."""
    room = render_size - view_size
    centre, radius = room / 2, room / 2
    if num_views == 1:
        return [(room // 2, room // 2)]
    out = []
    for v in range(num_views):
        angle = 2 * math.pi * v / num_views
        top = round(centre - radius * math.sin(angle))
        left = round(centre + radius * math.cos(angle))
        out.append((min(max(top, 0), room), min(max(left, 0), room)))
    return out


class SMuCoAgent:
    def __init__(
        self, cfg: SMuCoConfig, obs_shape: tuple[int, ...], action_dim: int, device: torch.device
    ) -> None:
        assert len(obs_shape) == 4, f"obs_shape: expected (cams, 3S, H, W), got {obs_shape}"
        self.cfg = cfg
        self.device = device
        channels = obs_shape[1]
        transition_ll = cfg.ll_inputs == "transition"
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
            decoder_input_dim=2 * cfg.latent_dim + action_dim if transition_ll else None,
        ).to(device)
        # The target critic's encoders: a Polyak copy, or the online ones (Algorithm 1).
        self.target_encoders = (
            copy.deepcopy(self.model.encoders).requires_grad_(False) if cfg.target_encoder else None
        )
        self.actor = Actor(
            cfg.latent_dim, action_dim, cfg.hidden_dim, (cfg.log_std_min, cfg.log_std_max)
        ).to(device)
        self.critic = DoubleQ(cfg.latent_dim, action_dim, cfg.hidden_dim).to(device)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = torch.tensor(
            math.log(cfg.init_temperature), device=device, requires_grad=True
        )
        self.target_entropy = -float(action_dim)
        self.windows = fixed_offsets(cfg.num_views, cfg.render_size, cfg.view_size)

        # Fused Adam: one kernel per step over all of an optimizer's tensors instead of a loop
        # over them, the same update up to rounding (docs/benchmarks.md); where torch has no
        # fused kernel for the device, the loop.
        fused = device.type in ("cpu", "cuda") or None
        self.model_opt = torch.optim.Adam(self.model.parameters(), lr=cfg.lr, fused=fused)
        critic_params = list(self.critic.parameters())
        if cfg.critic_trains_encoder:  # the encoders join the critic's optimizer (SAC-AE)
            critic_params += list(self.model.encoders.parameters())
        self.critic_opt = torch.optim.Adam(critic_params, lr=cfg.lr, fused=fused)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr, fused=fused)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.lr, fused=fused)
        self.optimizers = {
            "model": self.model_opt,
            "critic": self.critic_opt,
            "actor": self.actor_opt,
            "alpha": self.alpha_opt,
        }
        terms = [
            name
            for name, on in (
                ("rec", cfg.use_rec),
                ("ll", cfg.use_ll),
                ("tc", cfg.use_tc),
                ("cross_view", cfg.cross_view_alpha > 0),
            )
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
        """V views of every step for Eq. 8: (B, T+1, cams, 3S, H, W) uint8 ->
        (B, T+1, V, 3S, s, s) float."""
        cfg = self.cfg
        assert obs.ndim == 6, f"obs: expected (B, T+1, cams, 3S, H, W), got {tuple(obs.shape)}"
        b, steps, cams, c, h, w = obs.shape
        if cfg.view_windows == "fixed":
            return self.acting_views(obs.flatten(0, 1)).unflatten(0, (b, steps))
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
        """The V views the agent acts with: (N, cams, 3S, H, W) uint8 -> (N, V, 3S, s, s)
        float. View v is camera v mod cams through the centre window, or through its fixed
        window with view_windows='fixed'. One state has one representation."""
        cfg = self.cfg
        assert obs.ndim == 5, f"obs: expected (N, cams, 3S, H, W), got {tuple(obs.shape)}"
        cams = torch.arange(cfg.num_views, device=obs.device) % obs.shape[1]
        if cfg.view_windows == "random":
            return center_crop(obs[:, cams].float(), cfg.view_size)
        s = cfg.view_size
        windows = [
            obs[:, cam, :, top : top + s, left : left + s]
            for cam, (top, left) in zip(cams.tolist(), self.windows, strict=True)
        ]
        return torch.stack(windows, 1).float()

    def sac_views(self, obs: torch.Tensor, crops: int) -> torch.Tensor:
        """The views of the z SAC reads: the acting views when crops is 0, else `crops`
        random crops of each observation per view (DrQ's augmentation), stacked crop-major:
        (N, cams, 3S, H, W) -> (max(crops, 1) N, V, 3S, s, s)."""
        cfg = self.cfg
        if crops == 0:
            return self.acting_views(obs)
        copies = obs.repeat(crops, *([1] * (obs.ndim - 1)))
        return make_views(copies, cfg.num_views, "crop", cfg.view_size)

    def sac_features(
        self, obs: torch.Tensor, crops: int, encoders: torch.nn.ModuleList | None = None
    ) -> torch.Tensor:
        """The z SAC reads for observations (N, cams, 3S, H, W) uint8: a sample of the joint
        posterior of their `sac_views` (or its mean, sac_input='mean'), (max(crops, 1) N, D),
        through `encoders` (the target copy) or the online encoders."""
        post = self.model.posterior(self.sac_views(obs, crops), encoders)
        return post.rsample() if self.cfg.sac_input == "sample" else post.mean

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
        """z: the mean of the joint posterior on the views the agent acts with, (B,
        latent_dim). SAC reads this z when evaluating, and trains on it with sac_input='mean'
        and no crops (on samples of this posterior with 'sample')."""
        x = torch.as_tensor(obs, device=self.device)
        return self.model.posterior(self.acting_views(x)).mean

    # -- learning
    def update(self, replay: Replay, step: int) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        batch = replay.sample_sequences(cfg.batch_size, cfg.seq_len, self.device)
        obs = torch.as_tensor(batch["obs"], device=self.device)  # (B, T+1, cams, 3S, H, W)
        action = torch.as_tensor(batch["action"], device=self.device)  # (B, T, A)
        reward = torch.as_tensor(batch["reward"], device=self.device)  # (B, T)
        discount = torch.as_tensor(batch["discount"], device=self.device)  # (B, T)

        # Algorithm 1, line 12: the encoder, decoders and prior on Eq. 8.
        metrics = self.update_representation(self.sequence_views(obs), action)
        # Lines 13-15 on transitions of the same sequences, their z recomputed from the
        # replay's frames by the encoder just updated (Algorithm 1 stores z; docs/smuco.md).
        critic_metrics, h_obs = self.update_critic(*self.sac_batch(obs, action, reward, discount))
        metrics |= critic_metrics
        metrics |= self.update_actor_and_temperature(h_obs)
        soft_update(self.critic, self.target_critic, cfg.critic_tau)
        if self.target_encoders is not None:
            soft_update(self.model.encoders, self.target_encoders, cfg.encoder_tau)
        return metrics

    def sac_batch(
        self, obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor, discount: torch.Tensor
    ) -> tuple[torch.Tensor, ...]:
        """The N transitions SAC trains on, from B sequences: obs (N, cams, 3S, H, W), action
        (N, A), reward (N, 1), discount (N, 1), next obs, in (sequence, step) order."""
        if self.cfg.sac_transitions == "all":  # every step: slices, cheaper than an index
            return (
                obs[:, :-1].flatten(0, 1),
                action.flatten(0, 1),
                reward.reshape(-1, 1),
                discount.reshape(-1, 1),
                obs[:, 1:].flatten(0, 1),
            )
        rows, steps = self.sac_steps(*action.shape[:2])
        return (
            obs[rows, steps],
            action[rows, steps],
            reward[rows, steps, None],
            discount[rows, steps, None],
            obs[rows, steps + 1],
        )

    def sac_steps(self, b: int, t: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(sequence, step) indices of the transitions SAC trains on, flat over the batch."""
        rows = torch.arange(b, device=self.device)
        if self.cfg.sac_transitions == "one":
            return rows, torch.randint(0, t, (b,), device=self.device)
        steps = torch.arange(t, device=self.device)
        return rows.repeat_interleave(t), steps.repeat(b)

    def update_representation(
        self, views: torch.Tensor, action: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """One step on L = L_REC + ll_weight L_LL + L_TC (Eq. 8), the terms switched on,
        plus alpha times MVTCAE's cross-view term when cross_view_alpha > 0. views:
        (B, T+1, V, 3S, s, s); action: (B, T, A)."""
        cfg, model = self.cfg, self.model
        b, steps = views.shape[:2]
        experts = model.experts(views.flatten(0, 1))
        post = model.fuse(experts).unflatten(0, (b, steps))
        z = post.rsample()  # (B, T+1, D): reparameterized samples of q(z_t | o_t)
        terms: dict[str, torch.Tensor] = {}
        if cfg.use_rec:  # Eq. 9, on the posteriors of steps 0..T-1
            terms["rec_loss"] = rec_loss(post[:, :-1], cfg.num_views)
        if cfg.use_ll:  # Eq. 10, on steps 1..T
            inputs = z[:, 1:]
            if cfg.ll_inputs == "transition":  # Theorem 3.1's q_psi(o_t | z_t, z_{t-1}, a_{t-1})
                inputs = torch.cat([z[:, 1:], z[:, :-1], action], -1)
            recon = model.decode(inputs.flatten(0, 1)).unflatten(0, (b, steps - 1))
            target = views[:, 1:] / 255.0 - 0.5
            std = None if cfg.learn_decoder_std else cfg.decoder_std
            nll, sigma = ll_loss(recon, target, std)
            terms["ll_loss"] = cfg.ll_weight * nll
        if cfg.use_tc:  # Eq. 11, on steps 1..T
            prior = model.prior(z[:, :-1], action)
            terms["tc_loss"] = tc_loss(post[:, 1:], prior)
        if cfg.cross_view_alpha > 0:  # MVTCAE's cross-view term, on steps 1..T
            experts = experts.unflatten(0, (b, steps))
            terms["cross_view_loss"] = cfg.cross_view_alpha * cross_view_loss(
                post[:, 1:], experts[:, 1:]
            )
        loss = sum(terms.values())
        self.model_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.model_opt.step()
        metrics = {k: v.detach() for k, v in terms.items()}
        metrics["rep_loss"] = loss.detach()
        metrics["post_std"] = post.var.sqrt().mean().detach()
        if cfg.use_ll:
            metrics["decoder_std"] = sigma.mean().detach()
        return metrics

    def update_critic(
        self,
        obs: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        discount: torch.Tensor,
        next_obs: torch.Tensor,
    ) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """Algorithm 1, line 13: the clipped double-Q TD loss on (z_t, a_t, r_t, z_{t+1}) of N
        transitions (obs, next_obs: (N, cams, 3S, H, W) uint8; action (N, A); reward and
        discount (N, 1)), the target averaged over K crops of next_obs and the loss over M
        crops of obs (DrQ's Eq. 3-4; K = M = 1 on the acting views). z_t is encoded once,
        with the critic's gradient into the encoders when critic_trains_encoder. Returns the
        metrics and the detached z_t of the first crop, for the actor."""
        cfg = self.cfg
        k, m = max(cfg.target_crops, 1), max(cfg.critic_crops, 1)
        with torch.no_grad():
            h_next = self.sac_features(next_obs, cfg.target_crops, self.target_encoders)
            next_action, log_pi, _ = self.actor.sample(h_next)
            q1, q2 = self.target_critic(h_next, next_action)
            next_v = soft_value(q1, q2, log_pi, self.alpha).view(k, -1, 1).mean(0)
            target_q = td_target(reward, discount, cfg.discount, next_v)
        with torch.set_grad_enabled(cfg.critic_trains_encoder):
            h_obs = self.sac_features(obs, cfg.critic_crops)  # (M N, D)
        q1, q2 = self.critic(h_obs, action.repeat(m, 1))
        # The mean squared error over the M N rows is the mean of the M crops' losses.
        loss = critic_loss(q1, q2, target_q.repeat(m, 1))
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_opt.step()
        metrics = {
            "critic_loss": loss.detach(),
            "q": q1.mean().detach(),
            "target_q": target_q.mean().detach(),
        }
        return metrics, h_obs[: obs.shape[0]].detach()

    def update_actor_and_temperature(self, h_obs: torch.Tensor) -> dict[str, torch.Tensor]:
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
        state = {
            "model": self.model.state_dict(),
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "target_critic": self.target_critic.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "optimizers": {name: opt.state_dict() for name, opt in self.optimizers.items()},
        }
        if self.target_encoders is not None:
            state["target_encoders"] = self.target_encoders.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        self.model.load_state_dict(state["model"])
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.target_critic.load_state_dict(state["target_critic"])
        if self.target_encoders is not None:
            self.target_encoders.load_state_dict(state["target_encoders"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        for name, opt in self.optimizers.items():
            opt.load_state_dict(state["optimizers"][name])
