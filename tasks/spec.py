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
