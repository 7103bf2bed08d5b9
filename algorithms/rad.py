"""RAD: reinforcement learning with augmented data (Laskin et al., 2020), on SAC with the
SAC-AE encoder as CURL and RAD build it: its features are the LayerNorm output, with no tanh.

Observations are rendered at 100 px and randomly cropped to 84 px for every update (the
paper's best DMC augmentation); acting uses the centre crop. Observation and next
observation are cropped independently. The actor reads the conv trunk through a
stop-gradient, so the encoder is trained by the critic only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from algorithms.common.augment import (
    center_crop,
    random_color_jitter,
    random_crop,
    random_grayscale,
    random_rotate,
)
from algorithms.common.pixel_sac import (
    PixelSACNets,
    load_state,
    state_of,
    update_actor_and_temperature,
)
from algorithms.common.replay import Replay
from algorithms.common.sac import critic_loss, soft_update, soft_value, td_target
from algorithms.protocol import VIEW_MODES, check_choice, check_positive, view_batch

AUGMENTATIONS = ("crop", "grayscale", "rotate", "color_jitter")


@dataclass(frozen=True)
class RADConfig:
    """Defaults: the RAD paper's DMC hyperparameter table (its appendix) and its reference
    run script (`scripts/run.sh`), unless a field says otherwise."""

    render_size: int = 100
    """Rendered image size before the crop (the paper's pre-transform size)."""
    image_size: int = 84
    """Size the agent sees: random crops while updating, the centre crop while acting."""
    frame_stack: int = 3
    """Frames stacked per view."""
    augmentation: str = "crop"
    """Data augmentation applied at update time; crop is RAD's best on DMC. The others act
    on the centre crop."""
    batch_size: int = 128
    """Mini-batch size (the reference run script's 128)."""
    lr: float = 1e-3
    """Adam learning rate of critic, encoder and actor (2e-4 on cheetah-run, see TASK_OVERRIDES)."""
    alpha_lr: float = 1e-4
    """Adam learning rate of the temperature."""
    alpha_beta: float = 0.5
    """Adam beta1 of the temperature."""
    discount: float = 0.99
    """Discount gamma."""
    init_temperature: float = 0.1
    """Initial entropy temperature alpha."""
    critic_tau: float = 0.01
    """Soft update rate of the target Q networks."""
    encoder_tau: float = 0.05
    """Soft update rate of the target encoder."""
    target_update_every: int = 2
    """Agent steps between target updates."""
    actor_update_every: int = 2
    """Agent steps between actor and temperature updates."""
    feature_dim: int = 50
    """Encoder output size."""
    encoder_tanh: bool = False
    """Whether tanh squashes the encoder's LayerNorm output. False is RAD's (its reference
    code builds every encoder with `output_logits=True`, as CURL's does); SAC-AE and DrQ
    squash, which True reproduces."""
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
    views: str = "stack"
    """How this single-view agent consumes the task's views: 'stack' them along channels or
    keep the 'first'. DMC tasks have one camera, so both are the paper's setting."""

    def __post_init__(self) -> None:
        check_positive(
            self,
            "render_size",
            "image_size",
            "frame_stack",
            "batch_size",
            "lr",
            "alpha_lr",
            "init_temperature",
            "critic_tau",
            "encoder_tau",
            "target_update_every",
            "actor_update_every",
            "feature_dim",
            "hidden_dim",
            "num_layers",
            "num_filters",
            "replay_capacity",
        )
        if self.image_size > self.render_size:
            raise ValueError(
                f"image_size={self.image_size} must not exceed render_size={self.render_size}"
            )
        if not 0.0 < self.discount <= 1.0:
            raise ValueError(f"discount={self.discount} must lie in (0, 1]")
        check_choice(self, "augmentation", AUGMENTATIONS)
        check_choice(self, "views", VIEW_MODES)


PRESETS: dict[str, dict] = {
    "paper": {},
    # cpu: crops of 48 from 56 px, batch 64, a 2-layer conv trunk and 256-unit MLPs, so that
    # the cpu preset's 300k frames of cartpole-swingup take about 80 minutes of one CPU core
    # (docs/validation.md).
    "cpu": {
        "render_size": 56,
        "image_size": 48,
        "batch_size": 64,
        "num_layers": 2,
        "hidden_dim": 256,
        "seed_steps": 250,
    },
    "debug": {
        "render_size": 40,
        "image_size": 32,
        "batch_size": 8,
        "hidden_dim": 32,
        "feature_dim": 16,
        "num_filters": 8,
        "num_layers": 2,
        "seed_steps": 50,
    },
}
# RAD's table: learning rate 2e-4 on cheetah-run, 1e-3 elsewhere.
TASK_OVERRIDES: dict[str, dict] = {"dmc/cheetah-run": {"lr": 2e-4}}


class RADAgent:
    metrics = ("critic_loss", "q", "target_q", "actor_loss", "alpha_loss", "alpha", "entropy")

    def __init__(
        self, cfg: RADConfig, obs_shape: tuple[int, ...], action_dim: int, device: torch.device
    ) -> None:
        self.cfg = cfg
        self.device = device
        views, channels = obs_shape[:2]
        in_channels = channels * views if cfg.views == "stack" else channels
        self.nets = PixelSACNets(
            (in_channels, cfg.image_size, cfg.image_size),
            action_dim,
            feature_dim=cfg.feature_dim,
            hidden_dim=cfg.hidden_dim,
            num_layers=cfg.num_layers,
            num_filters=cfg.num_filters,
            log_std_bounds=(cfg.log_std_min, cfg.log_std_max),
            init_temperature=cfg.init_temperature,
            head_tanh=cfg.encoder_tanh,
        ).to(device)
        self.critic_opt = torch.optim.Adam(self.nets.critic_parameters(), lr=cfg.lr)
        self.actor_opt = torch.optim.Adam(self.nets.actor_parameters(), lr=cfg.lr)
        self.alpha_opt = torch.optim.Adam(
            [self.nets.log_alpha], lr=cfg.alpha_lr, betas=(cfg.alpha_beta, 0.999)
        )
        self.optimizers = {
            "critic": self.critic_opt,
            "actor": self.actor_opt,
            "alpha": self.alpha_opt,
        }

    def _obs(self, obs: np.ndarray) -> torch.Tensor:
        return view_batch(torch.as_tensor(obs, device=self.device), self.cfg.views)

    def augment(self, obs: torch.Tensor) -> torch.Tensor:
        size = self.cfg.image_size
        if self.cfg.augmentation == "crop":
            return random_crop(obs, size)
        obs = center_crop(obs, size)
        if self.cfg.augmentation == "grayscale":
            return random_grayscale(obs)
        if self.cfg.augmentation == "rotate":
            return random_rotate(obs)
        return random_color_jitter(obs)

    @torch.no_grad()
    def act(self, obs: np.ndarray, *, sample: bool) -> np.ndarray:
        x = center_crop(self._obs(obs[None]), self.cfg.image_size)
        action, _, mean = self.nets.actor.sample(self.nets.actor_features(x))
        return (action if sample else mean)[0].cpu().numpy()

    @torch.no_grad()
    def features(self, obs: np.ndarray) -> torch.Tensor:
        """The critic's encoder output (conv trunk, critic head: (B, feature_dim)) on the
        centre crop the agent acts on."""
        return self.nets.critic_features(center_crop(self._obs(obs), self.cfg.image_size))

    def update(self, replay: Replay, step: int) -> dict[str, float]:
        cfg = self.cfg
        batch = replay.sample_transitions(cfg.batch_size, self.device)
        obs = self.augment(self._obs(batch["obs"]))
        next_obs = self.augment(self._obs(batch["next_obs"]))
        action = torch.as_tensor(batch["action"], device=self.device)
        reward = torch.as_tensor(batch["reward"], device=self.device)[:, None]
        discount = torch.as_tensor(batch["discount"], device=self.device)[:, None]

        metrics = self.update_critic(obs, action, reward, discount, next_obs)
        if step % cfg.actor_update_every == 0:
            metrics |= update_actor_and_temperature(self.nets, self.actor_opt, self.alpha_opt, obs)
        if step % cfg.target_update_every == 0:
            soft_update(self.nets.critic, self.nets.target_critic, cfg.critic_tau)
            soft_update(self.nets.trunk, self.nets.target_trunk, cfg.encoder_tau)
            soft_update(self.nets.critic_head, self.nets.target_head, cfg.encoder_tau)
        return metrics

    def update_critic(self, obs, action, reward, discount, next_obs) -> dict[str, float]:
        nets = self.nets
        with torch.no_grad():
            next_action, log_pi, _ = nets.actor.sample(nets.actor_features(next_obs))
            q1, q2 = nets.target_critic(nets.target_features(next_obs), next_action)
            target_q = td_target(
                reward, discount, self.cfg.discount, soft_value(q1, q2, log_pi, nets.alpha)
            )
        q1, q2 = nets.critic(nets.critic_features(obs), action)
        loss = critic_loss(q1, q2, target_q)
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_opt.step()
        return {
            "critic_loss": loss.detach(),
            "q": q1.mean().detach(),
            "target_q": target_q.mean().detach(),
        }

    def state_dict(self) -> dict:
        return state_of(self.nets, self.optimizers)

    def load_state_dict(self, state: dict) -> None:
        load_state(self.nets, self.optimizers, state)
