"""The network set of a pixel SAC agent in the SAC-AE family (SAC-AE, CURL, RAD, DrQ).

A conv trunk shared by critic and actor, a head and a double Q network for the critic, a
head and a policy for the actor, target copies of the critic side, and the log temperature.
Only containers and forward helpers live here; each agent writes its own update.
"""

from __future__ import annotations

import copy
import math

import torch
from torch import nn

from algorithms.common.encoder import ConvTrunk, Head
from algorithms.common.sac import Actor, DoubleQ, actor_loss, frozen, temperature_loss


class PixelSACNets(nn.Module):
    def __init__(
        self,
        obs_shape: tuple[int, int, int],
        action_dim: int,
        *,
        feature_dim: int,
        hidden_dim: int,
        num_layers: int,
        num_filters: int,
        log_std_bounds: tuple[float, float],
        init_temperature: float,
        head_tanh: bool = True,
    ) -> None:
        super().__init__()
        self.trunk = ConvTrunk(obs_shape, num_layers, num_filters)
        self.critic_head = Head(self.trunk.out_dim, feature_dim, tanh=head_tanh)
        self.critic = DoubleQ(feature_dim, action_dim, hidden_dim)
        self.actor_head = Head(self.trunk.out_dim, feature_dim, tanh=head_tanh)
        self.actor = Actor(feature_dim, action_dim, hidden_dim, log_std_bounds)
        self.target_trunk = copy.deepcopy(self.trunk).requires_grad_(False)
        self.target_head = copy.deepcopy(self.critic_head).requires_grad_(False)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(init_temperature)))
        self.target_entropy = -float(action_dim)

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp()

    def critic_parameters(self) -> list[nn.Parameter]:
        return [*self.trunk.parameters(), *self.critic_head.parameters(), *self.critic.parameters()]

    def actor_parameters(self) -> list[nn.Parameter]:
        return [*self.actor_head.parameters(), *self.actor.parameters()]

    def critic_features(self, obs: torch.Tensor) -> torch.Tensor:
        return self.critic_head(self.trunk(obs))

    @torch.no_grad()
    def target_features(self, obs: torch.Tensor) -> torch.Tensor:
        return self.target_head(self.target_trunk(obs))

    def actor_features(self, obs: torch.Tensor) -> torch.Tensor:
        # The stop-gradient of SAC-AE: the actor never trains the shared conv trunk.
        return self.actor_head(self.trunk(obs).detach())


def update_actor_and_temperature(
    nets: PixelSACNets,
    actor_opt: torch.optim.Optimizer,
    alpha_opt: torch.optim.Optimizer,
    obs: torch.Tensor,
) -> dict[str, float]:
    """The SAC-AE actor and temperature step shared by RAD and DrQ (both inherit it
    unchanged): the actor's features come through the stop-gradient on the conv trunk and
    the critic only scores the action, so neither trunk nor critic is trained here."""
    # One trunk pass serves both heads; the stop-gradient keeps the actor off the trunk.
    with torch.no_grad():
        conv = nets.trunk(obs)
        h_critic = nets.critic_head(conv)
    action, log_pi, _ = nets.actor.sample(nets.actor_head(conv))
    with frozen(nets.critic):
        q1, q2 = nets.critic(h_critic, action)
    loss = actor_loss(q1, q2, log_pi, nets.alpha.detach())
    actor_opt.zero_grad(set_to_none=True)
    loss.backward()
    actor_opt.step()
    # Temperature: toward the target entropy -|A|.
    a_loss = temperature_loss(nets.log_alpha, log_pi, nets.target_entropy)
    alpha_opt.zero_grad(set_to_none=True)
    a_loss.backward()
    alpha_opt.step()
    return {
        "actor_loss": loss.detach(),
        "alpha_loss": a_loss.detach(),
        "alpha": nets.alpha.detach(),
        "entropy": -log_pi.mean().detach(),
    }


def state_of(nets: nn.Module, optimizers: dict[str, torch.optim.Optimizer]) -> dict:
    """Networks (targets included) and optimizer states, for a checkpoint."""
    return {"nets": nets.state_dict()} | {
        name: opt.state_dict() for name, opt in optimizers.items()
    }


def load_state(nets: nn.Module, optimizers: dict[str, torch.optim.Optimizer], state: dict) -> None:
    nets.load_state_dict(state["nets"])
    for name, opt in optimizers.items():
        opt.load_state_dict(state[name])
