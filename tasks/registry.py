"""The task table: every task id the harness knows, with its per-task settings.

Action repeat follows the PlaNet benchmark convention (Hafner et al., 2019, in the
appendix; reused by CURL, RAD and DrQ): cartpole 8, reacher 4, cheetah 4, finger 2,
ball_in_cup 4, walker 2. The SMuCo paper's other four tasks (acrobot, humanoid, hopper, fish)
have no PlaNet value; they use 2, the value DreamerV2 and DrQ-v2 use on every DMC task.

The SAPIEN suite is one manipulation task in the paper's four view settings, at action repeat 1
(its definition: tasks/sapien.py and docs/sapien.md).
"""

from __future__ import annotations

from tasks.spec import TaskSpec

DMC_RANGE = (0.0, 1000.0)
"""dm_control rewards lie in [0, 1] per simulator step and episodes last 1000 steps."""
SAPIEN_RANGE = (0.0, 500.0)
"""The basic manipulation task's dense reward lies in [0, 5] per control step (5 at success)
and episodes last 100 steps (docs/sapien.md); the paper's returns (20-446) lie inside."""
SAPIEN_SETTINGS = ("uh", "ud", "hd", "uhd")
"""The paper's view settings of its SAPIEN task, in its Table 2 order: which of the upward (u),
horizontal (h) and diagonal (d) cameras an agent sees (Figure 4's caption)."""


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


def _sapien(setting: str) -> TaskSpec:
    return TaskSpec(
        id=f"sapien/basic_manipulation-{setting}",
        suite="sapien",
        domain="basic_manipulation",
        task=setting,
        action_repeat=1,
        return_range=SAPIEN_RANGE,
        cameras=tuple(setting),
        # 100 control steps at 20 Hz (physics at 100 Hz, ManiSkill's defaults); success does
        # not end an episode, so that a budget of frames is always whole episodes.
        episode_frames=100,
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
        *(_sapien(setting) for setting in SAPIEN_SETTINGS),
    )
}

# `--suite NAME` expands to the paper's tasks of that suite.
SUITES: dict[str, tuple[str, ...]] = {
    suite: tuple(t.id for t in TASKS.values() if t.suite == suite and t.in_paper)
    for suite in ("dmc", "sapien")
}

PAPER_TASKS: tuple[str, ...] = (*SUITES["dmc"], *SUITES["sapien"])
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
    if spec.suite == "sapien":
        from tasks.sapien import SapienEnv

        return SapienEnv(
            spec,
            seed=seed,
            render_size=render_size,
            frame_stack=frame_stack,
            action_repeat=action_repeat or spec.action_repeat,
        )
    raise KeyError(f"suite {spec.suite!r} has no environment builder")
