"""PI-SAC: SAC with a predictive-information representation (Lee, Fischer, Liu, Guo, Lee,
Canny and Guadarrama, 2020, "Predictive Information Accelerates Learning in RL").

A port of the authors' TensorFlow code (google-research/pisac at fdebf61; file names below
are of that repository). The encoder e is trained by the critic's gradient and by a
contrastive Conditional Entropy Bottleneck (CEB, Fischer, 2020) that predicts the future
from the past: X is the stacked observation o_t with the actions a_t..a_{t+S-1}, Y is
o_{t+S} with the rewards r_t..r_{t+S-1} (S = frame_stack, so X and Y share no frame), and
Y' = o_{t+S+1} with r_{t+1}..r_{t+S} smooths the forward encoder. The backward encoder b is
an exponential moving average of e and takes no gradient.

One update, in `train_pisac.py`'s order, on one window of S + 2 observations:
  1. critic step on (o_t, a_t, r_t, o_{t+1}); its gradient trains e;
  2. actor step on e(o_t) from before step 1, held fixed; then the temperature;
  3. soft update of the target critics and of e's target copy (tau);
  4. the CEB step on the same window, re-encoding X with the updated e;
  5. b <- EMA(e) (its own rate).
Before the first update the loop calls `pretrain` for `pretrain_updates` CEB-only steps
(4 and 5 alone), the reference's `initial_feature_step`.

Where this SAC differs from the project's shared pieces (algorithms/common/sac.py) it says
so next to the code: the temperature's loss is on log alpha, the target entropy is
-dim(A)/2, the policy's std is exp(.) with no bounds, the critic loss carries a weight of 0.5,
and every dense and conv layer starts from Glorot-uniform weights (Keras' default).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from algorithms.common.augment import random_shift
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


@dataclass(frozen=True)
class PISACConfig:
    """Defaults: the reference's `config/pisac.gin` and `train_pisac.train_eval`, unless a
    field says otherwise; per-task values are in TASK_OVERRIDES."""

    render_size: int = 84
    """Rendered image size in pixels (square); the shift keeps it."""
    frame_stack: int = 3
    """Frames stacked per observation; also the CEB's horizon S (`split_xy(y_len=S)`)."""
    pad: int = 4
    """Shift augmentation: mirror ('SYMMETRIC') padding in pixels before the random crop."""
    batch_size: int = 256
    """Windows per update, shared by the SAC and the CEB steps."""
    lr: float = 3e-4
    """Adam learning rate of the critic (with e), the actor and the temperature."""
    ceb_lr: float = 3e-4
    """Adam learning rate of the CEB step (e and both heads): `feature_lr`."""
    discount: float = 0.99
    """Discount gamma."""
    tau: float = 0.005
    """Soft update rate of the target critics and of e's target copy, every update."""
    ema_tau: float = 0.05
    """Rate of the backward encoder's moving average of e (`enc_ema_tau`)."""
    beta: float = 0.01
    """CEB's beta: the weight of the residual information I(X; Z | Y)."""
    forward_smoothing: float = 0.6
    """Weight of the smoothing term beta * (log e(z|x) - log b(z|y')) (`smooth_mode='b'`)."""
    feature_dim: int = 50
    """e's output: the features the actor and critic read (conv, fc, LayerNorm, no tanh)."""
    ceb_dim: int = 50
    """Dimension of the CEB representation z."""
    head_hidden: int = 128
    """Hidden units of the two CEB heads (two ReLU layers)."""
    hidden_dim: int = 256
    """Hidden units of the actor and critic MLPs (two hidden layers)."""
    num_layers: int = 4
    """Conv layers of the encoder (3x3, strides 2, 1, 1, ...)."""
    num_filters: int = 32
    """Filters per conv layer."""
    critic_loss_weight: float = 0.5
    """The critic loss is weight * (MSE_1 + MSE_2) (`SacAgent.critic_loss_weight`)."""
    init_log_alpha: float = 0.0
    """Initial log temperature."""
    action_condition: bool = True
    """The forward head reads the actions a_t..a_{t+S-1} with o_t (`ceb_action_condition`)."""
    reward_condition: bool = True
    """The backward head reads the rewards with o_{t+S} (`ceb_backward_encode_rewards`)."""
    replay_capacity: int = 100_000
    """Transitions kept in the replay."""
    seed_steps: int = 1000
    """Agent steps of uniform random actions before learning (`initial_collect_steps`)."""
    pretrain_updates: int = 0
    """CEB-only updates after the seed steps (`initial_feature_step`; per task, see
    TASK_OVERRIDES)."""
    views: str = "stack"
    """How the task's views are consumed: 'stack' them along channels or keep the 'first'."""

    def __post_init__(self) -> None:
        check_positive(
            self,
            "render_size",
            "frame_stack",
            "batch_size",
            "lr",
            "ceb_lr",
            "tau",
            "ema_tau",
            "feature_dim",
            "ceb_dim",
            "head_hidden",
            "hidden_dim",
            "num_layers",
            "num_filters",
            "replay_capacity",
        )
        if self.batch_size < 2:
            raise ValueError(f"batch_size={self.batch_size} must be >= 2 (the CEB contrasts rows)")
        if not 0 <= self.pad < self.render_size // 2:
            raise ValueError(f"pad={self.pad} must lie in [0, render_size/2)")
        if not 0.0 < self.discount <= 1.0:
            raise ValueError(f"discount={self.discount} must lie in (0, 1]")
        if self.beta < 0 or self.forward_smoothing < 0:
            raise ValueError("beta and forward_smoothing must be >= 0")
        if self.pretrain_updates < 0:
            raise ValueError(f"pretrain_updates={self.pretrain_updates} must be >= 0")
        check_choice(self, "views", VIEW_MODES)


PRESETS: dict[str, dict] = {
    "paper": {},
    # cpu: 48 px, a 2-layer conv trunk, batch 64 and 250 seed steps (with 1000 CEB-only
    # updates where the reference pretrains: PRESET_TASK_OVERRIDES), so that the validation
    # study on cartpole-swingup fits about an hour a core (docs/validation.md).
    "cpu": {
        "render_size": 48,
        "num_layers": 2,
        "batch_size": 64,
        "seed_steps": 250,
    },
    "debug": {
        "render_size": 32,
        "batch_size": 8,
        "hidden_dim": 32,
        "head_hidden": 16,
        "feature_dim": 16,
        "ceb_dim": 8,
        "num_filters": 8,
        "num_layers": 2,
        "seed_steps": 50,
        "pretrain_updates": 5,
    },
}

# The reference README's per-task table: action repeat, `initial_collect_steps` and
# `initial_feature_step`. Tasks it does not list (acrobot, humanoid, hopper-hop, fish) keep
# the task table's repeat and the gin file's 1000 seed steps and no pretraining.
TASK_OVERRIDES: dict[str, dict] = {
    "dmc/cartpole-swingup": {"action_repeat": 4, "seed_steps": 1000, "pretrain_updates": 5000},
    "dmc/reacher-easy": {"action_repeat": 4, "seed_steps": 1000, "pretrain_updates": 5000},
    "dmc/ball_in_cup-catch": {"action_repeat": 4, "seed_steps": 1000, "pretrain_updates": 5000},
    "dmc/finger-spin": {"action_repeat": 1, "seed_steps": 10000, "pretrain_updates": 0},
    "dmc/cheetah-run": {"action_repeat": 4, "seed_steps": 10000, "pretrain_updates": 10000},
    "dmc/walker-walk": {"action_repeat": 2, "seed_steps": 10000, "pretrain_updates": 10000},
}


# The cpu and debug presets keep every task at the task table's repeat (cartpole 8, as the
# validation study's DrQ and RAD curves it is read against; the reference uses 4) and shrink
# the schedule: cpu to 250 seed steps and 1000 CEB-only updates, debug to 50 and 5 (none on
# finger-spin, as the table).
def _shrunk(seed_steps: int, pretrain_updates: int) -> dict[str, dict]:
    return {
        task: {
            "action_repeat": 0,
            "seed_steps": seed_steps,
            "pretrain_updates": pretrain_updates if values["pretrain_updates"] else 0,
        }
        for task, values in TASK_OVERRIDES.items()
    }


PRESET_TASK_OVERRIDES: dict[str, dict[str, dict]] = {
    "cpu": _shrunk(250, 1000),
    "debug": _shrunk(50, 5),
}


def variance_scaling_(weight: torch.Tensor, scale: float) -> None:
    """tf.compat.v1.variance_scaling_initializer(scale): a normal truncated at 2 std, with
    std sqrt(scale / fan_in) corrected for the truncation."""
    std = math.sqrt(scale / weight.shape[1]) / 0.87962566103423978
    nn.init.trunc_normal_(weight, std=std, a=-2 * std, b=2 * std)


class _FRNFunction(torch.autograd.Function):
    """FRN and TLU in one op with a hand-written backward: autograd's graph of the same
    formula (a mean, an rsqrt, two products, a maximum) costs about twice as much here,
    most of it in `maximum`'s backward. At a tie y = tau the gradient goes to y, as
    TensorFlow's `tf.maximum` sends it to its first argument (torch's splits it)."""

    @staticmethod
    def forward(ctx, x, gamma, beta, tau, eps: float):
        r = torch.rsqrt(x.square().mean(dim=(-2, -1), keepdim=True) + eps)
        xn = x * r
        y = torch.addcmul(beta, gamma, xn)
        keep = y >= tau
        ctx.save_for_backward(xn, r, gamma, keep)
        return torch.where(keep, y, tau)

    @staticmethod
    def backward(ctx, grad):
        xn, r, gamma, keep = ctx.saved_tensors
        gy = grad * keep
        g_tau = (grad - gy).sum(dim=(0, 2, 3), keepdim=True)
        g_beta = gy.sum(dim=(0, 2, 3), keepdim=True)
        g_gamma = (gy * xn).sum(dim=(0, 2, 3), keepdim=True)
        g_xn = gy * gamma
        # d(x r)/dx with r = (mean(x^2) + eps)^(-1/2): r (g - xn mean(g xn)) per image, channel.
        g_x = r * (g_xn - xn * (g_xn * xn).mean(dim=(-2, -1), keepdim=True))
        return g_x, g_gamma, g_beta, g_tau, None


class FRN(nn.Module):
    """Filter response normalisation with a thresholded linear unit (Singh and Krishnan,
    2020): y = max(gamma * x / sqrt(mean_hw(x^2) + eps) + beta, tau), per channel."""

    def __init__(self, channels: int, eps: float = 1e-6) -> None:
        super().__init__()
        self.eps = eps
        self.gamma = nn.Parameter(torch.ones(1, channels, 1, 1))
        self.beta = nn.Parameter(torch.zeros(1, channels, 1, 1))
        self.tau = nn.Parameter(torch.zeros(1, channels, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _FRNFunction.apply(x, self.gamma, self.beta, self.tau, self.eps)


class FRNEncoder(nn.Module):
    """`encoders.FRNConv`: 3x3 convs (stride 2 first, then 1, 'valid'), each followed by
    FRN, then a dense layer and LayerNorm, no tanh. uint8 images in [0, 255] -> (B, dim)."""

    def __init__(self, in_shape: tuple[int, int, int], num_layers: int, num_filters: int, dim: int):
        super().__init__()
        layers: list[nn.Module] = []
        channels = in_shape[0]
        for i in range(num_layers):
            layers += [
                nn.Conv2d(channels, num_filters, 3, stride=2 if i == 0 else 1),
                FRN(num_filters),
            ]
            channels = num_filters
        self.convs = nn.Sequential(*layers, nn.Flatten())
        with torch.no_grad():
            flat = self.convs(torch.zeros(1, *in_shape)).shape[1]
        self.fc = nn.Linear(flat, dim)
        self.norm = nn.LayerNorm(dim, eps=1e-5)
        self.apply(glorot_init)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.norm(self.fc(self.convs(obs.float() / 255.0)))


class GaussianHead(nn.Module):
    """`encoders.MVNormalDiagParamHead` with its fixed scale of 1: the mean of a unit-variance
    Gaussian over z from the concatenated inputs. Two ReLU layers, a last layer started at
    variance scaling 1e-4, then BatchNorm on the output, in training mode (batch statistics)
    wherever it is used. Keras' BatchNorm epsilon (1e-3) and momentum (0.99) are kept. The
    reference's last layer also emits a scale half that the fixed scale ignores; it is left
    out, which BatchNorm (per unit) leaves without effect on the mean."""

    def __init__(self, in_dim: int, hidden: int, dim: int) -> None:
        super().__init__()
        self.net = mlp(in_dim, hidden, dim)
        self.net.apply(glorot_init)
        variance_scaling_(self.net[-1].weight, 1e-4)
        self.norm = nn.BatchNorm1d(dim, eps=1e-3, momentum=0.01)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.norm(self.net(torch.cat(inputs, dim=-1)))


class PISACActor(nn.Module):
    """tf-agents' ActorDistributionNetwork with PI-SAC's `sac_normal_projection_net`: two
    ReLU layers, then the mean and std = exp(.) of a tanh-squashed Gaussian. Unlike the
    project's `Actor` the log std has no bounds."""

    def __init__(self, feature_dim: int, action_dim: int, hidden_dim: int) -> None:
        super().__init__()
        self.net = mlp(feature_dim, hidden_dim, 2 * action_dim)
        self.apply(glorot_init)

    def sample(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        mu, log_std = self.net(h).chunk(2, dim=-1)
        return squashed_gaussian_sample(mu, log_std)


def unit_gaussian_log_prob(z: torch.Tensor, mu: torch.Tensor) -> torch.Tensor:
    """log N(z; mu, I), summed over the last axis (broadcasting over the others)."""
    d = z.shape[-1]
    return -0.5 * (z - mu).pow(2).sum(-1) - 0.5 * d * math.log(2 * math.pi)


def ceb_loss(
    z: torch.Tensor,
    mu_e: torch.Tensor,
    mu_b: torch.Tensor,
    mu_b_next: torch.Tensor | None,
    beta: float,
    smoothing: float,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The contrastive CEB loss of `ceb_task.CEB.loss` (pure contrastive, `smooth_mode='b'`),
    all distributions unit-variance Gaussians; z ~ e(z|x) (B, dim), mu_* (B, dim):

        beta (log e(z|x) - log b(z|y))                 residual information I(X; Z | Y)
        - [log b(z_i|y_i) - log mean_j b(z_i|y_j)]     the catgen bound on I(Y; Z), <= log B
        + smoothing * beta (log e(z|x) - log b(z|y'))  forward smoothing

    averaged over the batch. Returns the loss and its terms' batch means."""
    b = z.shape[0]
    log_e = unit_gaussian_log_prob(z, mu_e)
    i_xz_y = log_e - unit_gaussian_log_prob(z, mu_b)
    logits = unit_gaussian_log_prob(z[:, None, :], mu_b[None, :, :])  # (i, j): log b(z_i|y_j)
    i_yz = logits.diagonal() - torch.logsumexp(logits, dim=1) + math.log(b)
    loss = beta * i_xz_y - i_yz
    terms = {"i_xz_y": i_xz_y.mean(), "i_yz": i_yz.mean()}
    if mu_b_next is not None and smoothing > 0:
        i_xz_y_next = log_e - unit_gaussian_log_prob(z, mu_b_next)
        loss = loss + smoothing * beta * i_xz_y_next
        terms["i_xz_y_next"] = i_xz_y_next.mean()
    return loss.mean(), terms


class PISACNets(nn.Module):
    def __init__(self, obs_shape: tuple[int, int, int], action_dim: int, cfg: PISACConfig):
        super().__init__()
        s = cfg.frame_stack
        self.e = FRNEncoder(obs_shape, cfg.num_layers, cfg.num_filters, cfg.feature_dim)
        self.e_target = copy.deepcopy(self.e).requires_grad_(False)
        self.b = copy.deepcopy(self.e).requires_grad_(False)
        e_in = cfg.feature_dim + (s * action_dim if cfg.action_condition else 0)
        b_in = cfg.feature_dim + (s if cfg.reward_condition else 0)
        self.e_head = GaussianHead(e_in, cfg.head_hidden, cfg.ceb_dim)
        self.b_head = GaussianHead(b_in, cfg.head_hidden, cfg.ceb_dim)
        self.critic = DoubleQ(cfg.feature_dim, action_dim, cfg.hidden_dim)
        self.critic.apply(glorot_init)  # tf-agents' CriticNetwork, Glorot-uniform throughout
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor = PISACActor(cfg.feature_dim, action_dim, cfg.hidden_dim)
        self.log_alpha = nn.Parameter(torch.tensor(float(cfg.init_log_alpha)))
        self.target_entropy = -action_dim / 2.0  # `heuristic_target_entropy_type='-dim(A)/2'`

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp()


class PISACAgent:
    metrics = (
        "critic_loss",
        "q",
        "target_q",
        "actor_loss",
        "alpha_loss",
        "alpha",
        "entropy",
        "ceb_loss",
        "i_xz_y",
        "i_yz",
    )

    def __init__(
        self, cfg: PISACConfig, obs_shape: tuple[int, ...], action_dim: int, device: torch.device
    ) -> None:
        self.cfg = cfg
        self.device = device
        self.action_dim = action_dim
        views, channels, h, w = obs_shape
        in_channels = channels * views if cfg.views == "stack" else channels
        self.nets = PISACNets((in_channels, h, w), action_dim, cfg).to(device)
        nets = self.nets
        self.critic_opt = torch.optim.Adam(
            [*nets.e.parameters(), *nets.critic.parameters()], lr=cfg.lr
        )
        self.actor_opt = torch.optim.Adam(nets.actor.parameters(), lr=cfg.lr)
        self.alpha_opt = torch.optim.Adam([nets.log_alpha], lr=cfg.lr)
        self.ceb_opt = torch.optim.Adam(
            [*nets.e.parameters(), *nets.e_head.parameters(), *nets.b_head.parameters()],
            lr=cfg.ceb_lr,
        )
        self.optimizers = {
            "critic": self.critic_opt,
            "actor": self.actor_opt,
            "alpha": self.alpha_opt,
            "ceb": self.ceb_opt,
        }

    def _obs(self, obs) -> torch.Tensor:
        return view_batch(torch.as_tensor(obs, device=self.device), self.cfg.views)

    def _shift(self, obs: torch.Tensor) -> torch.Tensor:
        return random_shift(obs, self.cfg.pad, mode="symmetric")

    @torch.no_grad()
    def act(self, obs: np.ndarray, *, sample: bool) -> np.ndarray:
        # The reference acts on e's features of the unshifted observation (`obs_to_feature`).
        action, _, mean = self.nets.actor.sample(self.nets.e(self._obs(obs[None])))
        return (action if sample else mean)[0].cpu().numpy()

    @torch.no_grad()
    def features(self, obs: np.ndarray) -> torch.Tensor:
        """e's output (B, feature_dim) on the unshifted observation: what actor and critic
        read."""
        return self.nets.e(self._obs(obs))

    def window(self, replay: Replay) -> dict[str, torch.Tensor]:
        """One batch of windows of S + 2 observations (`split_xy`), each image shifted on its
        own: x0 = o_t, x1 = o_{t+1}, y0 = o_{t+S}, y1 = o_{t+S+1}; a0 = a_t..a_{t+S-1}
        flattened, r0 = r_t..r_{t+S-1}, r1 = r_{t+1}..r_{t+S}; SAC's a_t, r_t, d_t."""
        s = self.cfg.frame_stack
        seq = replay.sample_sequences(self.cfg.batch_size, s + 1, self.device)
        obs = seq["obs"]
        b = obs.shape[0]
        action = torch.as_tensor(seq["action"], device=self.device)
        reward = torch.as_tensor(seq["reward"], device=self.device)
        return {
            "x0": self._shift(self._obs(obs[:, 0])),
            "x1": self._shift(self._obs(obs[:, 1])),
            "y0": self._shift(self._obs(obs[:, s])),
            "y1": self._shift(self._obs(obs[:, s + 1])),
            "a0": action[:, :s].reshape(b, -1),
            "r0": reward[:, :s],
            "r1": reward[:, 1 : s + 1],
            "action": action[:, 0],
            "reward": reward[:, :1],
            "discount": torch.as_tensor(seq["discount"][:, :1], device=self.device),
        }

    def pretrain(self, replay: Replay, i: int) -> dict[str, float]:
        """One CEB-only update (the reference's pretraining loop: `model_train_step`)."""
        return self.update_ceb(self.window(replay))

    def update(self, replay: Replay, step: int) -> dict[str, float]:
        cfg, nets = self.cfg, self.nets
        w = self.window(replay)
        metrics = self.update_sac(w)
        soft_update(nets.e, nets.e_target, cfg.tau)
        soft_update(nets.critic, nets.target_critic, cfg.tau)
        metrics |= self.update_ceb(w)
        return metrics

    def update_sac(self, w: dict[str, torch.Tensor]) -> dict[str, float]:
        """`SacAgent.train_pix`: critic (with e), actor, temperature."""
        cfg, nets = self.cfg, self.nets
        h = nets.e(w["x0"])
        with torch.no_grad():
            next_action, log_pi, _ = nets.actor.sample(nets.e(w["x1"]))
            q1, q2 = nets.target_critic(nets.e_target(w["x1"]), next_action)
            next_v = soft_value(q1, q2, log_pi, nets.alpha)
            target_q = td_target(w["reward"], w["discount"], cfg.discount, next_v)
        q1, q2 = nets.critic(h, w["action"])
        # 0.5 (MSE_1 + MSE_2): the reference's critic_loss_weight; the shared loss has 1.
        loss = cfg.critic_loss_weight * critic_loss(q1, q2, target_q)
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_opt.step()

        # The actor reads the features computed before the critic's step, as the reference
        # does (its time_steps hold that tensor); the critic only scores the action.
        h = h.detach()
        action, log_pi, _ = nets.actor.sample(h)
        with frozen(nets.critic):
            qa1, qa2 = nets.critic(h, action)
        a_loss = actor_loss(qa1, qa2, log_pi, nets.alpha.detach())
        self.actor_opt.zero_grad(set_to_none=True)
        a_loss.backward()
        self.actor_opt.step()

        # Temperature: a fresh sample from the updated actor, and the loss on log alpha
        # (`log_alpha_in_alpha_loss=True`; the shared temperature_loss uses alpha).
        with torch.no_grad():
            _, log_pi, _ = nets.actor.sample(h)
        t_loss = (nets.log_alpha * (-log_pi - nets.target_entropy)).mean()
        self.alpha_opt.zero_grad(set_to_none=True)
        t_loss.backward()
        self.alpha_opt.step()
        return {
            "critic_loss": loss.detach(),
            "q": q1.mean().detach(),
            "target_q": target_q.mean().detach(),
            "actor_loss": a_loss.detach(),
            "alpha_loss": t_loss.detach(),
            "alpha": nets.alpha.detach(),
            "entropy": -log_pi.mean().detach(),
        }

    def update_ceb(self, w: dict[str, torch.Tensor]) -> dict[str, float]:
        """`CEBTask.train`, then b <- EMA(e): the gradient reaches e and both heads; b's
        features are computed without gradient, and the critic is not involved."""
        cfg, nets = self.cfg, self.nets
        feat_x = nets.e(w["x0"])
        mu_e = nets.e_head(feat_x, w["a0"]) if cfg.action_condition else nets.e_head(feat_x)
        z = mu_e + torch.randn_like(mu_e)  # a reparameterized sample of e(z|x) = N(mu_e, I)
        with torch.no_grad():
            feat_y0, feat_y1 = nets.b(w["y0"]), nets.b(w["y1"])
        if cfg.reward_condition:
            mu_b, mu_b_next = nets.b_head(feat_y0, w["r0"]), nets.b_head(feat_y1, w["r1"])
        else:
            mu_b, mu_b_next = nets.b_head(feat_y0), nets.b_head(feat_y1)
        loss, terms = ceb_loss(z, mu_e, mu_b, mu_b_next, cfg.beta, cfg.forward_smoothing)
        self.ceb_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.ceb_opt.step()
        soft_update(nets.e, nets.b, cfg.ema_tau)
        return {
            "ceb_loss": loss.detach(),
            "i_xz_y": terms["i_xz_y"].detach(),
            "i_yz": terms["i_yz"].detach(),
        }

    def state_dict(self) -> dict:
        return state_of(self.nets, self.optimizers)

    def load_state_dict(self, state: dict) -> None:
        load_state(self.nets, self.optimizers, state)
