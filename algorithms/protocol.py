"""The small interface every agent satisfies, and what the loop reads from its config."""

from __future__ import annotations

from typing import Protocol

import numpy as np
import torch

from algorithms.common.replay import Replay


class AgentConfig(Protocol):
    """Fields the training loop reads from any algorithm's config.

    Optional, read with `getattr(cfg, name, default)`:

    - `pretrain_updates: int` (0 if absent): N > 0 makes the loop call `Agent.pretrain` N
      times once the seed steps are done (see there).
    """

    render_size: int  # pixels per side the environment renders
    frame_stack: int  # frames stacked per view
    replay_capacity: int  # transitions kept
    seed_steps: int  # agent steps of uniform random actions before learning starts


class Agent(Protocol):
    """What the loop calls. Observations are uint8 (views, 3 * frame_stack, H, W).

    Optional: `recurrent: bool` (False if absent), a class attribute. True makes the loop call
    `act` as `act(obs, sample=..., first=..., prev_action=...)` (see there) and keep every
    checkpoint on an episode end, since the agent's recurrent state is not in its
    `state_dict` (docs/architecture.md, "Recurrent acting"). Not a protocol member, so that
    the other agents need not define it.
    """

    metrics: tuple[str, ...]  # the names `update` may return, stable across steps

    def act(self, obs: np.ndarray, *, sample: bool) -> np.ndarray:
        """An action in [-1, 1]: sampled while training, the policy's mean when evaluating.

        A recurrent agent's is `act(obs, *, sample, first: bool, prev_action: np.ndarray)`,
        called at every step of every episode, the seed steps (whose returned action the loop
        replaces by a uniform random one) and evaluations included: `first` is True at the
        first step after a reset, where `prev_action` is zeros (action_dim,) float32;
        otherwise `prev_action` is the action executed at the step before (float32). The
        agent resets its state at `first` and updates it from `prev_action` and `obs`.
        Evaluations run in a fork of torch's RNG, so that they may draw from it freely.
        """
        ...

    def update(self, replay: Replay, step: int) -> dict[str, float | torch.Tensor]:
        """One learning step at agent step `step`; returns scalar metrics, as 0-d tensors on
        the agent's device (the loop sums them there and reads them once an episode, so that
        an update never waits for a GPU) or python floats."""
        ...

    # Optional: `pretrain(self, replay: Replay, i: int) -> dict[str, float]`, one
    # representation-only update (PI-SAC's CEB-only updates, SLAC's model-only updates),
    # called only when the config's `pretrain_updates` N > 0: for i = 0..N-1 in order, once,
    # after the seed steps' transitions are in the replay and before the first `update` and
    # the next `act`. A resumed run goes on from the first i not done (the loop's counters
    # keep it); the metrics must be finite (they are checked, not logged). Not a protocol
    # member, so that agents without a pretraining phase need not define it.

    def features(self, obs: np.ndarray) -> torch.Tensor:
        """The representation the agent's critic reads, for a batch of uint8 observations
        (B, views, 3 * frame_stack, H, W): float (B, D), computed without gradient on the
        views the agent acts with. What research probes read out (experiments/); each agent
        documents what it returns."""
        ...

    def state_dict(self) -> dict:
        """Everything needed to continue training: networks, targets, optimizers."""
        ...

    def load_state_dict(self, state: dict) -> None: ...


def check_positive(cfg: object, *names: str) -> None:
    """Raises ValueError naming the first field of `names` that is not > 0."""
    for name in names:
        value = getattr(cfg, name)
        if not value > 0:
            raise ValueError(f"{name}={value!r} must be > 0")


def check_choice(cfg: object, name: str, choices: tuple[str, ...]) -> None:
    value = getattr(cfg, name)
    if value not in choices:
        raise ValueError(f"{name}={value!r}; valid choices: {', '.join(choices)}")


def view_batch(obs, mode: str):
    """How a single-view agent consumes the task's views: (B, V, C, H, W) -> (B, C', H, W).

    'stack' concatenates all views along channels; 'first' keeps the first view only.
    """
    if mode == "stack":
        return obs.reshape(obs.shape[0], -1, *obs.shape[-2:])
    return obs[:, 0]


VIEW_MODES = ("stack", "first")
