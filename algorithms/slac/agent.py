"""SLAC: soft actor-critic on the latent of a sequential model (Lee, Nagabandi, Abbeel and
Levine, 2020, "Stochastic Latent Actor-Critic: Deep Reinforcement Learning with a Latent
Variable Model").

A port of the authors' TensorFlow code (alexlee-gk/slac at 14a366e: `slac_agent.py`,
`configs/slac.gin`, `examples/v1/train_eval.py`), read beside the PyTorch port
toshikwa/slac.pytorch at 8b9d520 (`algo.py`, `trainer.py`). One update, on a batch of
windows of T + 1 = 9 frames, T actions and rewards, all losses computed from the weights
before the step (the reference computes them under one tape, then applies each gradient):

  model   the negative ELBO (model.py) on the first `model_batch_size` windows;
  critic  0.5 (MSE_1 + MSE_2) on z_T-1 = (z1, z2) sampled from the filter, the action
          a_T-1, the reward r_T-1, and the target critic on z_T (SLAC's Eq. 8);
  actor   on the compressor's features of the last T frames and the T - 1 actions between
          them (`actor_input='sequence_action_feature'`), scored by the critic on z_T-1;
  alpha   the temperature, its loss on log alpha, toward -dim(A);
then the target critic's soft update (tau, every step). The critic and actor read the
model's outputs through a stop-gradient (`critic_input_stop_gradient`,
`actor_input_stop_gradient`): RL gradients never reach the model.

Acting is recurrent (`recurrent = True`, docs/architecture.md): the agent keeps the last T
observations and T - 1 actions of the episode and re-encodes them with the current weights
at every step. Before T frames exist, the history repeats the episode's first frame with
zero actions (the reference's `filter_before_first_step`; the port pads black frames).
The loop's pretraining phase runs the reference's model-only updates
(`initial_model_train_steps`) after the random seed steps.
"""

from __future__ import annotations

import collections
import copy
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from algorithms.common.encoder import glorot_init
from algorithms.common.pixel_sac import load_state, state_of
from algorithms.common.replay import Replay
from algorithms.common.sac import (
    DoubleQ,
    actor_loss,
    critic_loss,
    frozen,
    mlp,
    soft_update,
    soft_value,
    squashed_gaussian_sample,
    td_target,
)
from algorithms.protocol import VIEW_MODES, check_choice, check_positive, view_batch
from algorithms.slac.model import LatentModel

IMAGE_SIZE = 64  # the compressor's last 4x4 'VALID' conv expects 64 px (4 stride-2 convs)
CRITIC_INPUTS = ("latent", "latent_history")


@dataclass(frozen=True)
class SLACConfig:
    """Defaults: the reference's `configs/slac.gin` and `train_eval` (the `paper` preset);
    per-task action repeats are in TASK_OVERRIDES."""

    render_size: int = IMAGE_SIZE
    """Rendered image size in pixels; the model is built for 64 (the reference's)."""
    frame_stack: int = 1
    """Frames per observation: one (the model's window carries the history)."""
    sequence_length: int = 8
    """T: actions per training window (T + 1 frames); the actor reads T frames."""
    batch_size: int = 256
    """Windows per SAC update (`batch_size`)."""
    model_batch_size: int = 32
    """Windows of the model's loss: the first ones of the SAC batch (`model_batch_size`;
    the port samples its own batch)."""
    pretrain_batch_size: int | None = None
    """Windows a model-only update samples (None: `model_batch_size`, the reference's)."""
    depth: int = 32
    """The compressor's and decoder's base depth (`base_depth`); features 8 x depth."""
    z1_dim: int = 32
    """Size of z1 (`latent1_size`)."""
    z2_dim: int = 256
    """Size of z2 (`latent2_size`)."""
    latent_hidden: int = 256
    """Hidden units of the model's MLPs (two leaky-ReLU layers; the reference: 8 x depth)."""
    decoder_std: float = math.sqrt(0.1)
    """The fixed std of p(x | z) (`decoder_stddev`)."""
    hidden_dim: int = 256
    """Hidden units of the actor's and critic's MLPs (two ReLU layers)."""
    model_lr: float = 1e-4
    """Adam learning rate of the model."""
    model_lr_warmup_updates: int = 0
    """The model's learning rate rises linearly from model_lr / N to model_lr over its first
    N = this many model-only updates, then stays (0: model_lr from the first update, the
    reference's). Adam's first steps move every weight by about its learning rate whatever
    the gradient's size; at 1e-3 that drives z1's stds to their 1e-5 floor within its first
    updates, and the KL's spike (5.8e10 nats on seed 0) leaves Adam's second moments of the compressor
    and the filter so large that they barely move for thousands of updates: the model
    stays on the mean image (docs/slac.md#the-kl-spike). The warm-up of Goyal et al. (2017)
    and Liu et al. (2020, RAdam's analysis of the same early steps)."""
    online_model_lr: float | None = None
    """The model's learning rate in its online updates, after pretraining (None: model_lr,
    the reference's one rate throughout). A faster model_lr that takes a short pretraining to
    the cart and the pole can, online, keep refitting single frames: it lets the `cpu`
    preset return to the reference's 1e-4 once the model is through
    (docs/slac.md#a-slower-model-online)."""
    lr: float = 3e-4
    """Adam learning rate of the actor, the critic and the temperature."""
    discount: float = 0.99
    """Discount gamma."""
    tau: float = 0.005
    """Soft update rate of the target critic, every update."""
    sac_updates_per_step: int = 1
    """SAC updates (critic, actor, temperature, target) an agent step takes, each on a batch
    of its own; the first one of a step also carries the model's update, the others read the
    model through no_grad (1: the reference's one model and one SAC update a step,
    `train_steps_per_iteration`). At the task table's repeat of 8 on cartpole, 2 give the SAC
    the reference's updates per frame at its repeat of 4 while the model keeps one a step."""
    critic_loss_weight: float = 0.5
    """The critic loss is weight * (MSE_1 + MSE_2) (`mean_squared_error, weights=0.5`)."""
    init_log_alpha: float = 0.0
    """Initial log temperature."""
    replay_capacity: int = 100_000
    """Transitions kept in the replay (`replay_buffer_capacity`)."""
    seed_steps: int = 10_000
    """Agent steps of uniform random actions before learning (`initial_collect_steps`)."""
    pretrain_updates: int = 100_000
    """Model-only updates after the seed steps (`initial_model_train_steps`)."""
    kl_warmup_updates: int = 0
    """Pretraining's KL weight rises linearly from 0 to 1 over its first this many model-only
    updates, then stays at 1 (0: Eq. 7's weight of 1 throughout, the reference's). A VAE's
    warm-up (Sønderby et al., 2016), not SLAC's; off in every preset
    (docs/slac.md#seed-0s-pretraining-rerun)."""
    critic_input: str = "latent"
    """What the critic reads beside the action: 'latent', the filter's sample z = (z1, z2)
    (SLAC's Eq. 8, every preset), or 'latent_history', z and the actor's input (the last T
    frames' features and T - 1 actions, detached like z). The second is not SLAC: a
    diagnostic ablation that gives the critic the pole's velocity, which the `cpu` preset's
    z_T hardly carries (docs/slac.md#what-the-critic-reads)."""
    views: str = "stack"
    """How the task's views are consumed: 'stack' them along channels (every camera is
    decoded) or keep the 'first'."""

    def __post_init__(self) -> None:
        check_positive(
            self,
            "sequence_length",
            "batch_size",
            "model_batch_size",
            "depth",
            "z1_dim",
            "z2_dim",
            "latent_hidden",
            "decoder_std",
            "hidden_dim",
            "model_lr",
            "lr",
            "tau",
            "sac_updates_per_step",
            "replay_capacity",
        )
        if self.render_size != IMAGE_SIZE:
            raise ValueError(
                f"render_size={self.render_size}: SLAC's model is built for {IMAGE_SIZE} px"
            )
        if self.frame_stack != 1:
            raise ValueError(f"frame_stack={self.frame_stack}: SLAC reads single frames (1)")
        if self.online_model_lr is not None and not self.online_model_lr > 0:
            raise ValueError(f"online_model_lr={self.online_model_lr} must be > 0 (or None)")
        if self.pretrain_batch_size is not None and self.pretrain_batch_size < 1:
            raise ValueError(f"pretrain_batch_size={self.pretrain_batch_size} must be >= 1")
        if self.model_batch_size > self.batch_size:
            raise ValueError(
                f"model_batch_size={self.model_batch_size} must be <= "
                f"batch_size={self.batch_size} (the model's windows are the batch's first)"
            )
        if not 0.0 < self.discount <= 1.0:
            raise ValueError(f"discount={self.discount} must lie in (0, 1]")
        if self.seed_steps < 0 or self.pretrain_updates < 0:
            raise ValueError("seed_steps and pretrain_updates must be >= 0")
        for key in ("kl_warmup_updates", "model_lr_warmup_updates"):
            if not 0 <= getattr(self, key) <= self.pretrain_updates:
                raise ValueError(
                    f"{key}={getattr(self, key)} must lie in "
                    f"[0, pretrain_updates={self.pretrain_updates}]"
                )
        check_choice(self, "views", VIEW_MODES)
        check_choice(self, "critic_input", CRITIC_INPUTS)


PRESETS: dict[str, dict] = {
    "paper": {},
    # cpu: the model at half depth with z2 and its MLPs at 128, and a schedule of 2500 seed
    # steps (20 random cartpole episodes) and 3000 model-only updates where the reference
    # has 10k and 100k (about a day on 2 cores), at the task table's action repeat
    # (PRESET_TASK_OVERRIDES). So few model updates reach the cart and the pole only at a
    # faster model (lr 1e-3) with the decoder variance at 0.004, the published sweep's
    # smallest; at the reference's lr and variance the decoder draws the background alone
    # (docs/slac.md#the-cpu-presets-model). Adam's first steps at lr 1e-3 collapse z1's stds
    # and the KL's spike freezes the compressor (docs/slac.md#the-kl-spike), so the model's
    # lr warms up over the first 1000 updates. Since 2026-12-23 (late) the model's online
    # updates take 16 windows (the issue's `cpu` value), which halves an update's cost
    # (docs/benchmarks.md); its model-only updates keep the 32 with which both pilot seeds'
    # models reached the objects (16 drew the background alone in probes before the
    # warm-up). The SAC takes two updates an agent step on 32 windows each: at repeat 8,
    # the reference's one SAC update every 4 frames, on the windows of one update on 64. The
    # temperature starts at 0.1 (DrQ's) where the reference's starts at 1: at lr 3e-4 it took
    # the second pilot's 6600 SAC updates to fall to 0.15, a policy near uniform for half of
    # the budget (docs/slac.md). The target critic's rate is 0.01 (DrQ's; the reference's
    # 0.005). Since 2026-12-24 the actor, the critic and the temperature learn at DrQ's 1e-3
    # (the reference's 3e-4): at 3e-4 the sixth pilot's policies levelled off at 164-212
    # from 40k frames on while their Q still rose, where DrQ reaches 379 at 1e-3 on as many
    # windows a step (docs/validation.md#slac).
    "cpu": {
        "depth": 16,
        "z2_dim": 128,
        "latent_hidden": 128,
        "batch_size": 32,
        "model_batch_size": 16,
        "pretrain_batch_size": 32,
        "sac_updates_per_step": 2,
        "model_lr": 1e-3,
        "decoder_std": math.sqrt(0.004),
        "seed_steps": 2500,
        "pretrain_updates": 3000,
        "model_lr_warmup_updates": 1000,
        "tau": 0.01,
        "init_log_alpha": math.log(0.1),
        "lr": 1e-3,
    },
    "debug": {
        "depth": 4,
        "z1_dim": 8,
        "z2_dim": 16,
        "latent_hidden": 32,
        "hidden_dim": 32,
        "batch_size": 8,
        "model_batch_size": 4,
        "sequence_length": 4,
        "seed_steps": 50,
        "pretrain_updates": 5,
    },
}

# `configs/dm_control_*.gin` and the published curves (`data/slac/*.csv`): finger-spin's
# curves were run at action repeat 1 though its gin file says 2. Tasks not listed keep the
# task table's repeat.
TASK_OVERRIDES: dict[str, dict] = {
    "dmc/cheetah-run": {"action_repeat": 4},
    "dmc/walker-walk": {"action_repeat": 2},
    "dmc/ball_in_cup-catch": {"action_repeat": 4},
    "dmc/cartpole-swingup": {"action_repeat": 4},
    "dmc/reacher-easy": {"action_repeat": 4},
    "dmc/finger-spin": {"action_repeat": 1},
}


# The cpu and debug presets keep each task at the task table's repeat (cartpole 8, as the
# validation study's DrQ curve it is read against; SLAC's is 4), as PI-SAC's do.
PRESET_TASK_OVERRIDES: dict[str, dict[str, dict]] = {
    preset: {task: {"action_repeat": 0} for task in TASK_OVERRIDES} for preset in ("cpu", "debug")
}


class SLACActor(nn.Module):
    """tf-agents' ActorDistributionNetwork as SLAC builds it: two ReLU layers, then the
    mean and log std (clipped to [-20, 2]) of a tanh-squashed Gaussian; Glorot-uniform."""

    def __init__(self, in_dim: int, action_dim: int, hidden_dim: int) -> None:
        super().__init__()
        self.net = mlp(in_dim, hidden_dim, 2 * action_dim)
        self.apply(glorot_init)

    def mean_action(self, h: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(h).chunk(2, dim=-1)[0])

    def sample(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        mu, log_std = self.net(h).chunk(2, dim=-1)
        return squashed_gaussian_sample(mu, log_std.clamp(-20.0, 2.0))


def actor_input(features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """The actor's input: features (B, T, F) of T frames and the T - 1 actions (B, T - 1, A)
    between them, flattened frame-major and concatenated: (B, T * F + (T - 1) * A)."""
    b = features.shape[0]
    return torch.cat([features.reshape(b, -1), actions.reshape(b, -1)], dim=-1)


def sac_actor_inputs(
    features: torch.Tensor, actions: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """A training window's actor inputs: features (B, T + 1, F) of x_0..x_T and actions
    (B, T, A); now = (x_0..x_T-1, a_0..a_T-2), next = (x_1..x_T, a_1..a_T-1): the histories
    the agent acted on at the window's last two steps."""
    return (
        actor_input(features[:, :-1], actions[:, :-1]),
        actor_input(features[:, 1:], actions[:, 1:]),
    )


class SLACNets(nn.Module):
    def __init__(self, in_channels: int, action_dim: int, cfg: SLACConfig) -> None:
        super().__init__()
        self.model = LatentModel(
            in_channels,
            action_dim,
            cfg.depth,
            cfg.z1_dim,
            cfg.z2_dim,
            cfg.latent_hidden,
            cfg.decoder_std,
        )
        t, f = cfg.sequence_length, self.model.compressor.feature_dim
        actor_dim = t * f + (t - 1) * action_dim
        self.actor = SLACActor(actor_dim, action_dim, cfg.hidden_dim)
        critic_dim = cfg.z1_dim + cfg.z2_dim
        if cfg.critic_input == "latent_history":
            critic_dim += actor_dim
        self.critic = DoubleQ(critic_dim, action_dim, cfg.hidden_dim)
        self.critic.apply(glorot_init)  # tf-agents' CriticNetwork, Glorot-uniform throughout
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.tensor(float(cfg.init_log_alpha)))
        self.target_entropy = -float(action_dim)

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp()


class SLACAgent:
    recurrent = True
    metrics = (
        "model_loss",
        "kl",
        "image_log_likelihood",
        "reward_log_likelihood",
        "image_mse",
        "critic_loss",
        "q",
        "target_q",
        "actor_loss",
        "alpha_loss",
        "alpha",
        "entropy",
    )

    def __init__(
        self, cfg: SLACConfig, obs_shape: tuple[int, ...], action_dim: int, device: torch.device
    ) -> None:
        self.cfg = cfg
        self.device = device
        self.action_dim = action_dim
        views, channels, h, w = obs_shape
        if (h, w) != (IMAGE_SIZE, IMAGE_SIZE):
            raise ValueError(f"SLAC needs {IMAGE_SIZE}x{IMAGE_SIZE} frames, got {h}x{w}")
        in_channels = channels * views if cfg.views == "stack" else channels
        self.nets = SLACNets(in_channels, action_dim, cfg).to(device)
        nets = self.nets
        self.model_opt = torch.optim.Adam(nets.model.parameters(), lr=cfg.model_lr)
        self.critic_opt = torch.optim.Adam(nets.critic.parameters(), lr=cfg.lr)
        self.actor_opt = torch.optim.Adam(nets.actor.parameters(), lr=cfg.lr)
        self.alpha_opt = torch.optim.Adam([nets.log_alpha], lr=cfg.lr)
        self.optimizers = {
            "model": self.model_opt,
            "critic": self.critic_opt,
            "actor": self.actor_opt,
            "alpha": self.alpha_opt,
        }
        t = cfg.sequence_length
        self._frames: collections.deque[np.ndarray] = collections.deque(maxlen=t)
        self._actions: collections.deque[np.ndarray] = collections.deque(maxlen=t - 1)

    # -- acting
    def _images(self, obs) -> torch.Tensor:
        """uint8 (..., V, C, H, W) -> float (..., C', H, W) in [0, 1] (views per cfg.views)."""
        x = torch.as_tensor(obs, device=self.device)
        lead = x.shape[:-4]
        x = view_batch(x.reshape(-1, *x.shape[-4:]), self.cfg.views)
        return x.reshape(*lead, *x.shape[1:]).float() / 255.0

    def history(self) -> tuple[np.ndarray, np.ndarray]:
        """The actor's window: the last T observations (T, V, C, H, W) uint8 and the T - 1
        actions between them (T - 1, A)."""
        return np.stack(self._frames), np.stack(self._actions)

    def history_input(self) -> torch.Tensor:
        """The actor's input (1, T * F + (T - 1) * A) on the history, encoded now."""
        frames, actions = self.history()
        features = self.nets.model.compressor(self._images(frames))
        return actor_input(features[None], torch.as_tensor(actions, device=self.device)[None])

    @torch.no_grad()
    def act(
        self,
        obs: np.ndarray,
        *,
        sample: bool,
        first: bool = False,
        prev_action: np.ndarray | None = None,
    ) -> np.ndarray:
        obs = np.array(obs)  # the history keeps its own copy of each frame
        if first:
            # `filter_before_first_step`: the first frame stands in for those before it,
            # with zero actions.
            self._frames.extend([obs] * self._frames.maxlen)
            self._actions.extend([np.zeros(self.action_dim, np.float32)] * self._actions.maxlen)
        else:
            if not self._frames or prev_action is None:
                raise ValueError(
                    "SLAC acts recurrently: call act(first=True) at an episode's start"
                )
            self._frames.append(obs)
            self._actions.append(np.asarray(prev_action, np.float32))
        h = self.history_input()
        if sample:
            action = self.nets.actor.sample(h)[0]
        else:
            action = self.nets.actor.mean_action(h)
        return action[0].cpu().numpy()

    @torch.no_grad()
    def features(self, obs: np.ndarray) -> torch.Tensor:
        """The filter's first step at its mean, for single observations (B, V, C, H, W):
        (mean of q(z1_0 | x), mean of q(z2_0 | z1_0) at that z1): (B, z1_dim + z2_dim). What
        the critic reads is a sample of the filter run over a window; a single frame gives
        positions, not velocities."""
        model = self.nets.model
        z1 = model.z1_first_posterior(model.compressor(self._images(obs)))[0]
        return torch.cat([z1, model.z2_first(z1)[0]], dim=-1)

    # -- learning
    def window(self, replay: Replay, batch_size: int) -> dict[str, torch.Tensor]:
        seq = replay.sample_sequences(batch_size, self.cfg.sequence_length, self.device)
        as_tensor = lambda x: torch.as_tensor(x, device=self.device)  # noqa: E731
        return {
            "images": self._images(seq["obs"]),
            "action": as_tensor(seq["action"]),
            "reward": as_tensor(seq["reward"]),
            "discount": as_tensor(seq["discount"]),
        }

    def pretrain(self, replay: Replay, i: int) -> dict[str, float]:
        """The i-th model-only update (`train_model`), on `pretrain_batch_size` windows."""
        w = self.window(replay, self.cfg.pretrain_batch_size or self.cfg.model_batch_size)
        for group in self.model_opt.param_groups:
            group["lr"] = self.model_lr(i)
        loss, terms = self.nets.model.loss(
            w["images"], w["action"], w["reward"], kl_weight=self.kl_weight(i)
        )
        self.model_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.model_opt.step()
        return {k: v.detach() for k, v in terms.items()}

    def model_lr(self, i: int) -> float:
        """The model's learning rate at the i-th (0-based) pretraining update: model_lr *
        (i + 1) / N over the first N = `model_lr_warmup_updates`, model_lr after and in every
        online update unless `online_model_lr` is set (`update` sets it)."""
        n = self.cfg.model_lr_warmup_updates
        return self.cfg.model_lr * (1.0 if i >= n else (i + 1) / n)

    def kl_weight(self, i: int) -> float:
        """The KL's weight at the i-th (0-based) pretraining update: (i + 1) / N over the
        first N = `kl_warmup_updates`, 1 after and in every online update."""
        n = self.cfg.kl_warmup_updates
        return 1.0 if i >= n else (i + 1) / n

    def losses(
        self, w: dict[str, torch.Tensor], model_loss: bool = True
    ) -> dict[str, torch.Tensor]:
        """The four losses of one update from the current weights; each reaches only its own
        parameters (model, critic, actor, log alpha). Also the metrics' tensors. Without
        `model_loss` (a step's further SAC updates), the model only encodes, under no_grad,
        and the model's terms are left out."""
        cfg, nets, model = self.cfg, self.nets, self.nets.model
        m = cfg.model_batch_size if model_loss else 0
        images, action = w["images"], w["action"]
        terms: dict[str, torch.Tensor] = {}
        # The model's windows are the batch's first m: their features and filter samples
        # carry the model's gradient, and serve the SAC losses detached, as the rest.
        if m:
            feat_m = model.compressor(images[:m])
            post_m = model.posterior(feat_m, action[:m])
            _, terms = model.loss(images[:m], action[:m], w["reward"][:m], feat_m, post_m)
            feats, z = feat_m.detach(), post_m.z.detach()
        if m < images.shape[0]:
            with torch.no_grad():
                feat_r = model.compressor(images[m:])
                z_r = model.posterior(feat_r, action[m:]).z
            feats = torch.cat([feats, feat_r]) if m else feat_r
            z = torch.cat([z, z_r]) if m else z_r
        h, next_h = sac_actor_inputs(feats, action)
        z_t, z_next, a_t = z[:, -2], z[:, -1], action[:, -1]
        if cfg.critic_input == "latent_history":  # the ablation; SLAC's critic reads z alone
            z_t, z_next = torch.cat([z_t, h], dim=-1), torch.cat([z_next, next_h], dim=-1)
        alpha = nets.alpha.detach()

        with torch.no_grad():
            next_action, next_log_pi, _ = nets.actor.sample(next_h)
            tq1, tq2 = nets.target_critic(z_next, next_action)
            next_v = soft_value(tq1, tq2, next_log_pi, alpha)
            target_q = td_target(w["reward"][:, -1:], w["discount"][:, -1:], cfg.discount, next_v)
        q1, q2 = nets.critic(z_t, a_t)
        c_loss = cfg.critic_loss_weight * critic_loss(q1, q2, target_q)

        new_action, log_pi, _ = nets.actor.sample(h)
        with frozen(nets.critic):
            qa1, qa2 = nets.critic(z_t, new_action)
        a_loss = actor_loss(qa1, qa2, log_pi, alpha)

        # The temperature: its own sample (`alpha_loss`), the loss on log alpha.
        with torch.no_grad():
            _, alpha_log_pi, _ = nets.actor.sample(h)
        t_loss = (nets.log_alpha * (-alpha_log_pi - nets.target_entropy)).mean()
        return terms | {
            "critic_loss": c_loss,
            "q": q1.mean().detach(),
            "target_q": target_q.mean(),
            "actor_loss": a_loss,
            "alpha_loss": t_loss,
            "entropy": -log_pi.mean().detach(),
        }

    def update(self, replay: Replay, step: int) -> dict[str, float]:
        """One agent step's updates: the model's and the first SAC update on one batch, then
        `sac_updates_per_step` - 1 SAC updates on batches of their own. The metrics are the
        first update's."""
        if self.cfg.online_model_lr is not None:
            for group in self.model_opt.param_groups:
                group["lr"] = self.cfg.online_model_lr
        metrics = self._step(self.window(replay, self.cfg.batch_size), model_loss=True)
        for _ in range(self.cfg.sac_updates_per_step - 1):
            self._step(self.window(replay, self.cfg.batch_size), model_loss=False)
        return metrics

    def _step(self, w: dict[str, torch.Tensor], model_loss: bool) -> dict[str, torch.Tensor]:
        out = self.losses(w, model_loss)
        names = list(self.optimizers) if model_loss else ["critic", "actor", "alpha"]
        for name in names:
            self.optimizers[name].zero_grad(set_to_none=True)
        # The parameter sets are disjoint and each loss reaches only its own (see `losses`),
        # so one backward pass of the sum gives every optimizer its loss's gradient.
        total = out["critic_loss"] + out["actor_loss"] + out["alpha_loss"]
        (total + out["model_loss"] if model_loss else total).backward()
        for name in names:
            self.optimizers[name].step()
        soft_update(self.nets.critic, self.nets.target_critic, self.cfg.tau)
        metrics = {k: v.detach() for k, v in out.items()}
        metrics["alpha"] = self.nets.alpha.detach()
        return metrics

    def state_dict(self) -> dict:
        return state_of(self.nets, self.optimizers)

    def load_state_dict(self, state: dict) -> None:
        load_state(self.nets, self.optimizers, state)
