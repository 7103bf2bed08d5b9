"""The task table: every task id the harness knows, with its per-task settings.

Action repeat follows the PlaNet benchmark convention (Hafner et al., 2019, in the
appendix; reused by CURL, RAD and DrQ): cartpole 8, reacher 4, cheetah 4, finger 2,
ball_in_cup 4, walker 2. The SMuCo paper's other four tasks (acrobot, humanoid, hopper, fish)
have no PlaNet value; they use 2, the value DreamerV2 and DrQ-v2 use on every DMC task.
"""

from __future__ import annotations

from tasks.spec import TaskSpec

DMC_RANGE = (0.0, 1000.0)
"""dm_control rewards lie in [0, 1] per simulator step and episodes last 1000 steps."""


def _dmc(domain: str, task: str, action_repeat: int, in_paper: bool = True) -> TaskSpec:
    return TaskSpec(
        id=f"dmc/{domain}-{task}",
        suite="dmc",
        domain=domain,
        task=task,
        action_repeat=action_repeat,
        return_range=DMC_RANGE,
        in_paper=in_paper,
    )


TASKS: dict[str, TaskSpec] = {
    t.id: t
    for t in (
        # The paper's tasks in its Table 2 order, which SUITES and PAPER_TASKS keep.
        _dmc("cheetah", "run", 4),
        _dmc("walker", "walk", 2),
        _dmc("ball_in_cup", "catch", 4),
        _dmc("finger", "spin", 2),
        _dmc("acrobot", "swingup", 2),
        _dmc("humanoid", "run", 2),
        _dmc("hopper", "hop", 2),
        _dmc("fish", "swim", 2),
        # Validation tasks, outside the paper's suite.
        _dmc("cartpole", "swingup", 8, in_paper=False),
        _dmc("reacher", "easy", 4, in_paper=False),
    )
}

# `--suite NAME` expands to the paper's tasks of that suite.
SUITES: dict[str, tuple[str, ...]] = {
    "dmc": tuple(t.id for t in TASKS.values() if t.suite == "dmc" and t.in_paper),
}

PAPER_TASKS: tuple[str, ...] = (
    *SUITES["dmc"],
    # No SAPIEN environment here yet: these are rows of the paper's table, not tasks.
    "sapien/basic_manipulation-uh",
    "sapien/basic_manipulation-ud",
    "sapien/basic_manipulation-hd",
    "sapien/basic_manipulation-uhd",
)
"""The paper's Table 2 rows (and Figure 4 panels), in its order."""

ABLATION_TASK = "dmc/walker-walk"
"""The task of every ablation (Figures 5 and 6). Section 4.4: "We conduct these experiments
under the same visual control task: walker walk"."""


def get_task(task_id: str) -> TaskSpec:
    if task_id not in TASKS:
        raise KeyError(f"unknown task {task_id!r}; valid tasks: {', '.join(TASKS)}")
    return TASKS[task_id]


def make_env(
    task_id: str,
    *,
    seed: int,
    render_size: int,
    frame_stack: int,
    action_repeat: int | None = None,
    cameras: tuple[int, ...] | None = None,
):
    """Builds the environment for `task_id` with observations (views, 3 * frame_stack, H, W),
    one view per camera of `cameras` (None: the task's own, `TaskSpec.cameras`)."""
    spec = get_task(task_id)
    if spec.suite == "dmc":
        # Imported here, not at the top: reading the task table (the aggregation, `harness
        # list`) then needs neither MuJoCo nor a renderer.
        from tasks.dmc import DMCEnv

        return DMCEnv(
            spec,
            seed=seed,
            render_size=render_size,
            frame_stack=frame_stack,
            action_repeat=action_repeat or spec.action_repeat,
            cameras=cameras,
        )
    raise KeyError(f"suite {spec.suite!r} has no environment builder")
