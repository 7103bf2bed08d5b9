"""The agents, each chosen by name from one explicit table."""

from __future__ import annotations

from dataclasses import dataclass, field

from algorithms import drq, pisac, rad, slac, smuco


@dataclass(frozen=True)
class AlgorithmEntry:
    config: type
    """The algorithm's config dataclass; its defaults are the paper's settings."""
    agent: type
    """The agent class, built as agent(config, obs_shape, action_dim, device)."""
    presets: dict[str, dict]
    """Overrides per preset name (`paper`, `cpu`, `debug`)."""
    task_overrides: dict[str, dict]
    """Per-task settings from the algorithm's paper, applied under every preset."""
    preset_task_overrides: dict[str, dict[str, dict]] = field(default_factory=dict)
    """Per-task settings under one preset alone: preset name -> task id -> settings, applied
    above `task_overrides` (so a `cpu` preset can shrink a paper's per-task value) and below
    `--frames` and `--set`; `harness.config.resolve` checks the names."""
    readings: dict[str, dict] = field(default_factory=dict)
    """Named readings of the method: name -> the agent settings where it departs from the
    config's defaults, chosen by `--set reading=NAME` (the config's `reading` field) and
    applied above every preset and per-task layer, below the other `--set` keys. A preset
    changes scale; a reading changes the method."""


ALGORITHMS: dict[str, AlgorithmEntry] = {
    "rad": AlgorithmEntry(rad.RADConfig, rad.RADAgent, rad.PRESETS, rad.TASK_OVERRIDES),
    "drq": AlgorithmEntry(drq.DrQConfig, drq.DrQAgent, drq.PRESETS, drq.TASK_OVERRIDES),
    "pisac": AlgorithmEntry(
        pisac.PISACConfig,
        pisac.PISACAgent,
        pisac.PRESETS,
        pisac.TASK_OVERRIDES,
        pisac.PRESET_TASK_OVERRIDES,
    ),
    "slac": AlgorithmEntry(
        slac.SLACConfig,
        slac.SLACAgent,
        slac.PRESETS,
        slac.TASK_OVERRIDES,
        slac.PRESET_TASK_OVERRIDES,
    ),
    "smuco": AlgorithmEntry(
        smuco.SMuCoConfig,
        smuco.SMuCoAgent,
        smuco.PRESETS,
        smuco.TASK_OVERRIDES,
        readings=smuco.READINGS,
    ),
}
