"""DrQ: data-regularized Q (Kostrikov, Yarats and Fergus, 2020, "Image Augmentation Is All
You Need"), on SAC with the SAC-AE encoder.

The augmentation is a random shift (replicate-pad by 4, crop back). The critic's target is
averaged over K shifts of the next observation and its loss over M shifts of the observation
(the paper's Eq. 3 and 4, Algorithm 1); the actor reads the first shift through a
stop-gradient on the conv trunk, so the encoder is trained by the critic only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from algorithms.common.augment import random_shift
from algorithms.common.pixel_sac import (
    PixelSACNets,
    load_state,
    state_of,
    update_actor_and_temperature,
)
from algorithms.common.replay import Replay
from algorithms.common.sac import critic_loss, soft_update, soft_value, td_target
from algorithms.protocol import VIEW_MODES, check_choice, check_positive, view_batch


@dataclass(frozen=True)
class DrQConfig:
    """Defaults: the DrQ paper's DMC hyperparameter table (its appendix), unless a field says
    otherwise."""

    render_size: int = 84
    """Rendered image size in pixels (square); the shift keeps it."""
    frame_stack: int = 3
    """Frames stacked per view."""
    pad: int = 4
    """Shift augmentation: replicate padding in pixels before the random crop."""
    target_augs: int = 2
    """K: shifts of the next observation averaged in the critic's target."""
    q_augs: int = 2
    """M: shifts of the observation averaged in the critic's loss."""
    batch_size: int = 512
    """Mini-batch size."""
    lr: float = 1e-3
    """Adam learning rate of critic, encoder, actor and temperature."""
    discount: float = 0.99
    """Discount gamma."""
    init_temperature: float = 0.1
    """Initial entropy temperature alpha."""
    critic_tau: float = 0.01
    """Soft update rate of the target critic and target encoder."""
    target_update_every: int = 2
    """Agent steps between target updates."""
    actor_update_every: int = 2
    """Agent steps between actor and temperature updates."""
    feature_dim: int = 50
    """Encoder output size."""
    hidden_dim: int = 1024
    """Hidden units of the actor and critic MLPs (two hidden layers)."""
    num_layers: int = 4
    """Conv layers in the encoder."""
    num_filters: int = 32
    """Filters per conv layer."""
    log_std_min: float = -10.0
    """Lower bound of the policy's log standard deviation."""
    log_std_max: float = 2.0
    """Upper bound of the policy's log standard deviation."""
    replay_capacity: int = 100_000
    """Transitions kept in the replay."""
    seed_steps: int = 1000
    """Agent steps of uniform random actions before the first update."""
    fused_augs: bool = False
    """Encode the M shifts of the observation in one pass of the critic's encoder, and the K
    shifts of the next observation in one pass of each encoder the target reads, instead of
    one pass per shift: the same losses (Eq. 3 and 4), fewer and larger conv calls."""
    views: str = "stack"
    """How this single-view agent consumes the task's views: 'stack' them along channels or
    keep the 'first'. DMC tasks have one camera, so both are the paper's setting."""

    def __post_init__(self) -> None:
        check_positive(
            self,
            "render_size",
            "frame_stack",
            "target_augs",
            "q_augs",
            "batch_size",
            "lr",
            "init_temperature",
            "critic_tau",
            "target_update_every",
            "actor_update_every",
            "feature_dim",
            "hidden_dim",
            "num_layers",
            "num_filters",
            "replay_capacity",
        )
        if not 0.0 <= self.pad < self.render_size // 2:
            raise ValueError(f"pad={self.pad} must lie in [0, render_size/2)")
        if not 0.0 < self.discount <= 1.0:
            raise ValueError(f"discount={self.discount} must lie in (0, 1]")
        check_choice(self, "views", VIEW_MODES)


# Presets: the paper's settings are the defaults; `cpu` learns cartpole-swingup on 2 cores,
# `debug` finishes a run in seconds.
PRESETS: dict[str, dict] = {
    "paper": {},
    # cpu: 48 px, batch 64, a 2-layer conv trunk and 256-unit MLPs, so that 50k frames of
    # cartpole-swingup take about 20 minutes of one CPU core and the cpu preset's 300k about
    # two hours (docs/validation.md, docs/experiments-log.md).
    "cpu": {
        "render_size": 48,
        "batch_size": 64,
        "num_layers": 2,
        "hidden_dim": 256,
        "seed_steps": 250,
    },
    "debug": {
        "render_size": 32,
        "batch_size": 8,
        "hidden_dim": 32,
        "feature_dim": 16,
        "num_filters": 8,
        "num_layers": 2,
        "seed_steps": 50,
    },
}
TASK_OVERRIDES: dict[str, dict] = {}


class DrQAgent:
    metrics = ("critic_loss", "q", "target_q", "actor_loss", "alpha_loss", "alpha", "entropy")

    def __init__(
        self, cfg: DrQConfig, obs_shape: tuple[int, ...], action_dim: int, device: torch.device
    ) -> None:
        self.cfg = cfg
        self.device = device
        self.action_dim = action_dim
        views, channels, h, w = obs_shape
        in_channels = channels * views if cfg.views == "stack" else channels
        self.nets = PixelSACNets(
            (in_channels, h, w),
            action_dim,
            feature_dim=cfg.feature_dim,
            hidden_dim=cfg.hidden_dim,
            num_layers=cfg.num_layers,
            num_filters=cfg.num_filters,
            log_std_bounds=(cfg.log_std_min, cfg.log_std_max),
            init_temperature=cfg.init_temperature,
        ).to(device)
        self.critic_opt = torch.optim.Adam(self.nets.critic_parameters(), lr=cfg.lr)
        self.actor_opt = torch.optim.Adam(self.nets.actor_parameters(), lr=cfg.lr)
        self.alpha_opt = torch.optim.Adam([self.nets.log_alpha], lr=cfg.lr)
        self.optimizers = {
            "critic": self.critic_opt,
            "actor": self.actor_opt,
            "alpha": self.alpha_opt,
        }

    def _obs(self, obs: np.ndarray) -> torch.Tensor:
        return view_batch(torch.as_tensor(obs, device=self.device), self.cfg.views)

    @torch.no_grad()
    def act(self, obs: np.ndarray, *, sample: bool) -> np.ndarray:
        h = self.nets.actor_features(self._obs(obs[None]))
        action, _, mean = self.nets.actor.sample(h)
        return (action if sample else mean)[0].cpu().numpy()

    @torch.no_grad()
    def features(self, obs: np.ndarray) -> torch.Tensor:
        """The critic's encoder output (conv trunk, critic head: (B, feature_dim)) on the
        unshifted observation the agent acts on."""
        return self.nets.critic_features(self._obs(obs))

    def update(self, replay: Replay, step: int) -> dict[str, float]:
        cfg = self.cfg
        batch = replay.sample_transitions(cfg.batch_size, self.device)
        obs, next_obs = self._obs(batch["obs"]), self._obs(batch["next_obs"])
        action = torch.as_tensor(batch["action"], device=self.device)
        reward = torch.as_tensor(batch["reward"], device=self.device)[:, None]
        discount = torch.as_tensor(batch["discount"], device=self.device)[:, None]
        obs_augs = [random_shift(obs, cfg.pad) for _ in range(cfg.q_augs)]
        next_augs = [random_shift(next_obs, cfg.pad) for _ in range(cfg.target_augs)]

        metrics = self.update_critic(obs_augs, action, reward, discount, next_augs)
        if step % cfg.actor_update_every == 0:
            metrics |= update_actor_and_temperature(
                self.nets, self.actor_opt, self.alpha_opt, obs_augs[0]
            )
        if step % cfg.target_update_every == 0:
            soft_update(self.nets.trunk, self.nets.target_trunk, cfg.critic_tau)
            soft_update(self.nets.critic_head, self.nets.target_head, cfg.critic_tau)
            soft_update(self.nets.critic, self.nets.target_critic, cfg.critic_tau)
        return metrics

    def update_critic(self, obs_augs, action, reward, discount, next_augs) -> dict[str, float]:
        nets, cfg = self.nets, self.cfg
        k = m = 1  # shifts per encoder pass
        if cfg.fused_augs:  # each list as one batch of (K or M) * B
            k, m = len(next_augs), len(obs_augs)
            next_augs, obs_augs = [torch.cat(next_augs)], [torch.cat(obs_augs)]
        # Target: the TD target averaged over K shifts of the next observation.
        with torch.no_grad():
            targets = []
            for next_obs in next_augs:
                next_action, log_pi, _ = nets.actor.sample(nets.actor_features(next_obs))
                q1, q2 = nets.target_critic(nets.target_features(next_obs), next_action)
                next_v = soft_value(q1, q2, log_pi, nets.alpha).view(k, -1, 1)
                targets.append(td_target(reward, discount, cfg.discount, next_v))
            target_q = torch.cat(targets).mean(0)
        # Loss: averaged over M shifts of the observation. (The reference code sums the M
        # terms; the paper's Eq. 4 averages them.) A fused batch's mean squared error is the
        # mean of its M shifts' errors.
        if m > 1:
            action, target_q = action.repeat(m, 1), target_q.repeat(m, 1)
        losses, q_mean = [], 0.0
        for obs in obs_augs:
            q1, q2 = nets.critic(nets.critic_features(obs), action)
            losses.append(critic_loss(q1, q2, target_q))
            q_mean += q1.detach().mean() / len(obs_augs)
        loss = torch.stack(losses).mean()
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_opt.step()
        return {
            "critic_loss": loss.detach(),
            "q": q_mean,
            "target_q": target_q.mean().detach(),
        }

    def state_dict(self) -> dict:
        return state_of(self.nets, self.optimizers)

    def load_state_dict(self, state: dict) -> None:
        load_state(self.nets, self.optimizers, state)
