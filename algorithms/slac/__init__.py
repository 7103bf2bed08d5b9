"""SLAC: the latent model (model.py) and the agent that acts and learns with it (agent.py)."""

from algorithms.slac.agent import (
    PRESET_TASK_OVERRIDES,
    PRESETS,
    TASK_OVERRIDES,
    SLACAgent,
    SLACConfig,
)

__all__ = ["PRESET_TASK_OVERRIDES", "PRESETS", "TASK_OVERRIDES", "SLACAgent", "SLACConfig"]
