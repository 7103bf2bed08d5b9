"""What one task is: the record the task table holds and the environments are built from."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TaskSpec:
    """One task: where it comes from and the settings that belong to it, not to an agent."""

    id: str
    suite: str
    domain: str
    task: str
    action_repeat: int
    return_range: tuple[float, float]
    cameras: tuple[int | str, ...] = (0,)
    """The cameras observations stack, in order: dm_control camera ids (DMC), or the names of
    the view setting's cameras (SAPIEN: "u", "h", "d", tasks/sapien.py)."""
    episode_frames: int = 1000
    in_paper: bool = True

    def check_action_repeat(self, action_repeat: int) -> None:
        """Raises ValueError unless `action_repeat` is a positive divisor of the episode's
        frames (budgets and evaluations fall on whole episodes)."""
        if action_repeat < 1 or self.episode_frames % action_repeat:
            raise ValueError(
                f"action_repeat={action_repeat} must divide the episode's {self.episode_frames} frames"
            )
