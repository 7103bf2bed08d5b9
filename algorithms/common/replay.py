"""A replay that stores every rendered frame once, episode by episode.

Frames are kept as uint8 (views, 3, H, W), never stacked or cropped: stacks are rebuilt at
sample time from the last `frame_stack` frames of the same episode (the first frame repeated
at the episode's start, as the environment's frame stack does). An episode of L steps holds
L + 1 frames and L actions, rewards and discounts; `discount` is 0 after a true termination
and 1 after a time-limit end, so time-limit ends bootstrap and terminations do not.
"""

from __future__ import annotations

import numpy as np
import torch


class _Episode:
    """Preallocated arrays for one episode; `length` counts the steps stored so far."""

    def __init__(self, first_frame: np.ndarray, max_steps: int, action_dim: int) -> None:
        self.frames = np.empty((max_steps + 1, *first_frame.shape), dtype=np.uint8)
        self.frames[0] = first_frame
        self.action = np.empty((max_steps, action_dim), dtype=np.float32)
        self.reward = np.empty(max_steps, dtype=np.float32)
        self.discount = np.empty(max_steps, dtype=np.float32)
        self.length = 0

    def trim(self) -> None:
        """Frees the unused tail once the episode has ended early."""
        n = self.length
        self.frames = self.frames[: n + 1].copy()
        self.action, self.reward, self.discount = (
            self.action[:n].copy(),
            self.reward[:n].copy(),
            self.discount[:n].copy(),
        )

    @property
    def nbytes(self) -> int:
        n = self.length
        per_step = self.action[0].nbytes + self.reward[0].nbytes + self.discount[0].nbytes
        return (n + 1) * self.frames[0].nbytes + n * per_step


def stage(batch: dict[str, np.ndarray], device: torch.device | None) -> dict:
    """A sampled batch as tensors on `device` (None: the numpy arrays as they are). On a CPU
    the tensors share the arrays' memory; to a GPU each array goes through pinned memory and
    a non-blocking copy, one per array and batch, so that the update queued behind it never
    waits on a pageable copy."""
    if device is None:
        return batch
    device = torch.device(device)
    out = {}
    for key, array in batch.items():
        tensor = torch.from_numpy(np.ascontiguousarray(array))
        if device.type == "cuda":
            tensor = tensor.pin_memory().to(device, non_blocking=True)
        elif device.type != "cpu":
            tensor = tensor.to(device)
        out[key] = tensor
    return out


class Replay:
    """Episode-structured replay with uniform sampling over stored transitions."""

    def __init__(
        self,
        capacity: int,
        frame_stack: int,
        max_episode_steps: int,
        action_dim: int,
        seed: int,
    ) -> None:
        if capacity < max_episode_steps:
            raise ValueError(
                f"replay capacity {capacity} is below one episode ({max_episode_steps})"
            )
        self.capacity = capacity
        self.frame_stack = frame_stack
        self.max_episode_steps = max_episode_steps
        self.action_dim = action_dim
        self.rng = np.random.default_rng(seed)
        self.episodes: list[_Episode] = []
        self._open = False  # whether the last episode is still being written

    # -- writing
    def start_episode(self, frame: np.ndarray) -> None:
        """Stores the first frame (views, 3, H, W) of a new episode."""
        if self._open:
            raise RuntimeError("start_episode called while an episode is still open")
        self.episodes.append(_Episode(frame, self.max_episode_steps, self.action_dim))
        self._open = True

    def add(
        self, action: np.ndarray, reward: float, discount: float, frame: np.ndarray, done: bool
    ) -> None:
        """Stores one step: the action taken, what it earned, and the frame it led to."""
        ep = self.episodes[-1]
        if not self._open or ep.length >= self.max_episode_steps:
            raise RuntimeError("add called with no open episode or past its maximum length")
        t = ep.length
        ep.action[t] = action
        ep.reward[t] = reward
        ep.discount[t] = discount
        ep.frames[t + 1] = frame
        ep.length += 1
        if done:
            if ep.length < self.max_episode_steps:
                ep.trim()
            self._open = False
        while self.num_transitions > self.capacity and len(self.episodes) > 1:
            self.episodes.pop(0)

    # -- reading
    @property
    def num_transitions(self) -> int:
        return sum(ep.length for ep in self.episodes)

    @property
    def nbytes(self) -> int:
        return sum(ep.nbytes for ep in self.episodes)

    def _choose(self, batch_size: int, span: int) -> tuple[np.ndarray, np.ndarray]:
        """Uniform (episode, start) pairs such that start + span <= episode length."""
        counts = np.array([max(ep.length - span + 1, 0) for ep in self.episodes], dtype=np.int64)
        total = counts.sum()
        if total == 0:
            raise ValueError(f"the replay holds no stretch of {span} steps inside one episode")
        flat = self.rng.integers(total, size=batch_size)
        ends = np.cumsum(counts)
        ep_idx = np.searchsorted(ends, flat, side="right")
        start = flat - (ends[ep_idx] - counts[ep_idx])
        return ep_idx, start

    def _stack(self, ep: _Episode, t: np.ndarray) -> np.ndarray:
        """Frame stacks ending at frame indices t (any shape) -> (*t.shape, views, 3S, H, W)."""
        s = self.frame_stack
        idx = np.maximum(t[..., None] - np.arange(s - 1, -1, -1), 0)  # oldest first
        frames = np.moveaxis(ep.frames[idx], -5, -4)  # (*t, V, S, 3, H, W)
        return frames.reshape(*frames.shape[:-5], frames.shape[-5], -1, *frames.shape[-2:])

    def sample_transitions(self, batch_size: int, device: torch.device | None = None) -> dict:
        """obs, next_obs: (B, V, 3S, H, W) uint8; action (B, A); reward, discount (B,).
        numpy arrays, or with `device` tensors staged there (`stage`)."""
        seq = self.sample_sequences(batch_size, 1)
        return stage(
            {
                "obs": seq["obs"][:, 0],
                "next_obs": seq["obs"][:, 1],
                "action": seq["action"][:, 0],
                "reward": seq["reward"][:, 0],
                "discount": seq["discount"][:, 0],
            },
            device,
        )

    def sample_sequences(
        self, batch_size: int, length: int, device: torch.device | None = None
    ) -> dict:
        """Contiguous stretches of `length` steps, never across an episode boundary.

        obs: (B, T+1, V, 3S, H, W) uint8 (obs[:, t] is the observation before action[:, t]);
        action (B, T, A); reward, discount (B, T). numpy arrays, or with `device` tensors
        staged there (`stage`).
        """
        ep_idx, start = self._choose(batch_size, length)
        first = self.episodes[0].frames[0]
        obs = np.empty(
            (
                batch_size,
                length + 1,
                first.shape[0],
                first.shape[1] * self.frame_stack,
                *first.shape[2:],
            ),
            dtype=np.uint8,
        )
        action = np.empty((batch_size, length, self.action_dim), dtype=np.float32)
        reward = np.empty((batch_size, length), dtype=np.float32)
        discount = np.empty((batch_size, length), dtype=np.float32)
        offsets = np.arange(length + 1)
        for e in np.unique(ep_idx):
            rows = np.flatnonzero(ep_idx == e)
            ep = self.episodes[e]
            t = start[rows][:, None] + offsets  # (n, T+1)
            obs[rows] = self._stack(ep, t)
            steps = t[:, :-1]
            action[rows] = ep.action[steps]
            reward[rows] = ep.reward[steps]
            discount[rows] = ep.discount[steps]
        batch = {"obs": obs, "action": action, "reward": reward, "discount": discount}
        return stage(batch, device)

    # -- checkpoints
    def state_dict(self) -> dict:
        """Tensors and plain python values only, so that a checkpoint loads with
        weights_only; the tensors share memory with the stored arrays (no copy)."""
        return {
            "episodes": [
                {
                    "frames": torch.from_numpy(ep.frames[: ep.length + 1]),
                    "action": torch.from_numpy(ep.action[: ep.length]),
                    "reward": torch.from_numpy(ep.reward[: ep.length]),
                    "discount": torch.from_numpy(ep.discount[: ep.length]),
                }
                for ep in self.episodes
            ],
            "open": self._open,
            "rng": self.rng.bit_generator.state,  # PCG64: a dict of python ints
        }

    def load_state_dict(self, state: dict) -> None:
        """The inverse of `state_dict`; the tensors must be on the CPU."""
        self.episodes = []
        for i, tensors in enumerate(state["episodes"]):
            saved = {key: t.numpy() for key, t in tensors.items()}
            ep = _Episode(saved["frames"][0], self.max_episode_steps, self.action_dim)
            n = len(saved["action"])
            ep.frames[: n + 1] = saved["frames"]
            ep.action[:n], ep.reward[:n], ep.discount[:n] = (
                saved["action"],
                saved["reward"],
                saved["discount"],
            )
            ep.length = n
            is_open = state["open"] and i == len(state["episodes"]) - 1
            if not is_open and n < self.max_episode_steps:
                ep.trim()
            self.episodes.append(ep)
        self._open = state["open"]
        self.rng.bit_generator.state = state["rng"]
