"""Environments with multi-view uint8 pixel observations, one layout for every suite."""

from tasks.registry import ABLATION_TASK, DMC_RANGE, PAPER_TASKS, SUITES, TASKS, get_task, make_env
from tasks.spec import TaskSpec

__all__ = [
    "ABLATION_TASK",
    "DMC_RANGE",
    "PAPER_TASKS",
    "SUITES",
    "TASKS",
    "TaskSpec",
    "get_task",
    "make_env",
]
