"""Environment frames per second: the harness's env against the raw simulator, same run.

Raw, for DMC = `physics` stepping `action_repeat` times and one `physics.render` per agent step
(the least any pixel wrapper must do); for SAPIEN = ManiSkill's own `step` of the scene, which
renders every camera of the setting. Harness = `tasks.make_env(...).step`, which adds action
scaling, reward summing and the per-camera frame stack. For SAPIEN tasks a second table splits
a step's cost between the physics and the cameras (`sapien_split`).

    python benchmarks/env_fps.py [--task dmc/cartpole-swingup] [--size 64,84] [--steps 300]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from dm_control import suite  # noqa: E402

from tasks import TASKS, make_env  # noqa: E402


def _maniskill(task_id: str, size: int):
    from tasks.sapien import CONTROL_MODE, BasicManipulationEnv, render_backend

    env = BasicManipulationEnv(
        cameras=TASKS[task_id].cameras,
        image_size=size,
        obs_mode="rgb",
        control_mode=CONTROL_MODE,
        sim_backend="cpu",
        render_backend=render_backend(),
    )
    env.reset(seed=0)
    return env


def raw_sapien_fps(task_id: str, size: int, steps: int) -> float:
    env = _maniskill(task_id, size)
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    for _ in range(steps):
        env.step(rng.uniform(-1, 1, env.single_action_space.shape).astype(np.float32))
    fps = steps / (time.perf_counter() - start)
    env.close()
    return fps


def sapien_split(task_id: str, size: int, steps: int) -> tuple[float, float]:
    """Milliseconds per control step of the physics alone (the controller and 5 PhysX steps,
    ManiSkill's `_step_action`) and of the observation alone (`get_obs`: the scene's render
    update, every camera's capture and the images' copy back)."""
    env = _maniskill(task_id, size)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (steps, *env.single_action_space.shape)).astype(np.float32)
    start = time.perf_counter()
    for action in actions:
        env._step_action(action)
    physics = (time.perf_counter() - start) / steps
    start = time.perf_counter()
    for _ in range(steps):
        env.get_obs()
    render = (time.perf_counter() - start) / steps
    env.close()
    return 1e3 * physics, 1e3 * render


def raw_fps(task_id: str, size: int, steps: int) -> float:
    spec = TASKS[task_id]
    if spec.suite == "sapien":
        return raw_sapien_fps(task_id, size, steps)
    env = suite.load(spec.domain, spec.task, task_kwargs={"random": 0})
    env.reset()
    rng = np.random.default_rng(0)
    a_spec = env.action_spec()
    frames = 0
    start = time.perf_counter()
    for _ in range(steps):
        action = rng.uniform(a_spec.minimum, a_spec.maximum)
        for _ in range(spec.action_repeat):
            ts = env.step(action)
            frames += 1
        env.physics.render(size, size, camera_id=0)
        if ts.last():
            env.reset()
    return frames / (time.perf_counter() - start)


def harness_fps(task_id: str, size: int, steps: int) -> float:
    env = make_env(task_id, seed=0, render_size=size, frame_stack=3)
    env.reset()
    rng = np.random.default_rng(0)
    frames = 0
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        frames += env.action_repeat
        if terminated or truncated:
            env.reset()
    return frames / (time.perf_counter() - start)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--task", default="dmc/cartpole-swingup,dmc/walker-walk")
    p.add_argument("--size", default="84", help="render sizes in pixels, comma-separated")
    p.add_argument("--steps", type=int, default=300)
    args = p.parse_args()
    print(
        "| task | action repeat | render px | raw simulator frames/s | harness frames/s "
        "| harness / raw |"
    )
    print("|---|---|---|---|---|---|")
    split = []
    for task in args.task.split(","):
        for size in map(int, args.size.split(",")):
            # SAPIEN sets its renderer up (about 20 s on lavapipe) when a process makes its
            # first environment, and again once all are gone: one held open spares the others.
            held = make_env(task, seed=0, render_size=size, frame_stack=1)
            raw_fps(task, size, 20)  # warm the renderer
            raw = raw_fps(task, size, args.steps)
            ours = harness_fps(task, size, args.steps)
            if TASKS[task].suite == "sapien":
                split.append((task, size, *sapien_split(task, size, args.steps)))
            held.close()
            repeat = TASKS[task].action_repeat
            print(
                f"| {task} | {repeat} | {size} | {raw:.1f} | {ours:.1f} | {ours / raw:.2f} |",
                flush=True,
            )
    if split:
        print("\n| task | render px | physics ms/step | cameras ms/step |\n|---|---|---|---|")
        for task, size, physics, render in split:
            print(f"| {task} | {size} | {physics:.1f} | {render:.1f} |")


if __name__ == "__main__":
    main()
