"""SMuCo: reinforcement learning for visual control via sequential multi-view total
correlation (Cheng et al.). model.py holds the networks and the loss terms of Eq. 8,
agent.py the config, its named readings, presets and the agent; docs/smuco.md argues every reading."""

from algorithms.smuco.agent import PRESETS, READINGS, TASK_OVERRIDES, SMuCoAgent, SMuCoConfig

__all__ = ["PRESETS", "READINGS", "TASK_OVERRIDES", "SMuCoAgent", "SMuCoConfig"]
