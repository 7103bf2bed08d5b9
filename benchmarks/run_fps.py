"""Training frames per second of a short run, split into rendering, the rest of the
environment's step, acting, the update and the replay, per algorithm, preset and setting.

python benchmarks/run_fps.py [--algo drq,rad] [--preset cpu] [--task dmc/cartpole-swingup]
    [--steps 300] [--parallel 2] [--rounds 2] [--threads 1]
    [--settings "fp32:;cl:channels_last=true;cl+lp0:channels_last=true,LP_NUM_THREADS=0"]
    [--code PATH]

Each measurement is a process of its own doing what the training loop does per agent step
(act, step the environment, store the transition, one update) after the preset's seed steps
of random actions, for `--steps` agent steps; `--parallel N` starts N of them at once (seeds
0..N-1), as the validation study runs two runs on two cores. Settings are `--set` overrides
(`name:key=value,...`, sets separated by ';'); an UPPER-CASE key is an environment variable of
the measuring processes instead (LP_NUM_THREADS: the threads of Mesa's llvmpipe renderer).
The sets are measured in turn, `--rounds` times interleaved, and each row's ratio is to the
first set's frames/s. `--code PATH`: the first set runs the checkout at PATH instead of this
one (its algorithms, tasks and harness on PYTHONPATH), so that the current code is measured
against an older commit in one run: `git worktree add /tmp/before <commit>`.

Rendering is the DMC environment's `_render` (the cameras); the environment's other time is
the simulator's steps and the wrapper. Times are medians over the processes and rounds of a
set; frames/s counts the environment frames of the timed steps (steps x action repeat).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PARTS = ("render", "env", "act", "update", "replay")


def measure(algo: str, preset: str, task: str, steps: int, seed: int, overrides: dict) -> dict:
    """One process's run: seconds per agent step in each part, and frames per second."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import numpy as np
    import torch

    from algorithms import ALGORITHMS
    from algorithms.common.replay import Replay
    from harness.config import resolve
    from tasks import TASKS, make_env

    cfg = resolve(algo, task, seed, preset, overrides=overrides)
    a = cfg.agent
    torch.manual_seed(seed)
    env = make_env(task, seed=seed, render_size=a.render_size, frame_stack=a.frame_stack)
    spent = dict.fromkeys(PARTS, 0.0)
    if hasattr(env, "_render"):
        render = env._render

        def timed_render():
            start = time.perf_counter()
            out = render()
            spent["render"] += time.perf_counter() - start
            return out

        env._render = timed_render
    obs_shape, action_dim = env.observation_space.shape, env.action_space.shape[0]
    agent = ALGORITHMS[algo].agent(a, obs_shape, action_dim, torch.device("cpu"))
    # The compute settings as the loop applies them (an older checkout, `--code`, has none).
    settings = {k: getattr(cfg.train, k, False) for k in ("channels_last", "compile")}
    precision = getattr(cfg.train, "precision", "fp32")
    if precision != "fp32" or any(settings.values()):
        from algorithms.common import compute

        compute.configure(agent, torch.device("cpu"), precision=precision, **settings)
    act_mode = (
        torch.inference_mode if getattr(cfg.train, "inference_mode", False) else torch.no_grad
    )
    episode_steps = TASKS[task].episode_frames // cfg.action_repeat
    replay = Replay(a.replay_capacity, a.frame_stack, episode_steps, action_dim, seed)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset()
    replay.start_episode(env.last_frame)
    step = 0

    def one_step(random_action: bool) -> None:
        nonlocal obs, step
        t0 = time.perf_counter()
        if random_action:
            action = rng.uniform(-1, 1, action_dim).astype(np.float32)
        else:
            with act_mode():
                action = agent.act(obs, sample=True)
        t1 = time.perf_counter()
        obs, reward, terminated, truncated, info = env.step(action)
        t2 = time.perf_counter()
        done = terminated or truncated
        replay.add(action, reward, info["discount"], env.last_frame, done)
        if done:
            obs, _ = env.reset()
            replay.start_episode(env.last_frame)
        t3 = time.perf_counter()
        step += 1
        if not random_action:
            agent.update(replay, step)
        t4 = time.perf_counter()
        spent["act"] += t1 - t0
        spent["env"] += t2 - t1
        spent["replay"] += t3 - t2
        spent["update"] += t4 - t3

    for _ in range(a.seed_steps):
        one_step(True)
    for _ in range(3):  # the first updates (and a compilation) are not timed
        one_step(False)
    spent = dict.fromkeys(PARTS, 0.0)
    start = time.perf_counter()
    for _ in range(steps):
        one_step(False)
    wall = time.perf_counter() - start
    spent["env"] -= spent["render"]
    return {
        "fps": steps * cfg.action_repeat / wall,
        "s_per_step": wall / steps,
        **{k: v / steps for k, v in spent.items()},
    }


def run_set(args, name: str, overrides: dict, env_vars: dict, code: Path) -> list[dict]:
    """`--parallel` processes of one setting at once; their results."""
    env = os.environ | env_vars | {"PYTHONPATH": str(code), "OMP_NUM_THREADS": str(args.threads)}
    procs = []
    for seed in range(args.parallel):
        request = json.dumps(
            {
                "algo": args.algo_now,
                "preset": args.preset,
                "task": args.task,
                "steps": args.steps,
                "seed": seed,
                "overrides": overrides,
            }
        )
        procs.append(
            subprocess.Popen(
                [sys.executable, __file__, "--child", request],
                stdout=subprocess.PIPE,
                env=env,
                cwd=code,
                text=True,
            )
        )
    out = []
    for proc in procs:
        stdout, _ = proc.communicate()
        if proc.returncode:
            raise SystemExit(f"run_fps: setting {name!r} failed (exit {proc.returncode})")
        out.append(json.loads(stdout.strip().splitlines()[-1]))
    return out


def parse_settings(text: str) -> list[tuple[str, dict, dict]]:
    sets = []
    for part in filter(None, (p.strip() for p in text.split(";"))):
        name, _, pairs = part.partition(":")
        overrides, env_vars = {}, {}
        for pair in filter(None, (p.strip() for p in pairs.split(","))):
            key, sep, value = pair.partition("=")
            if not sep:
                raise SystemExit(f"run_fps: --settings {pair!r}: expected key=value")
            (env_vars if key.isupper() else overrides)[key] = value
        sets.append((name.strip(), overrides, env_vars))
    return sets or [("preset", {}, {})]


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--child", help=argparse.SUPPRESS)
    p.add_argument("--algo", default="drq,rad")
    p.add_argument("--preset", default="cpu")
    p.add_argument("--task", default="dmc/cartpole-swingup")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--parallel", type=int, default=2)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--threads", type=int, default=1, help="torch threads per process")
    p.add_argument("--settings", default="")
    p.add_argument("--code", type=Path, help="the checkout the first setting runs")
    args = p.parse_args()
    if args.child:
        import torch

        torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
        r = json.loads(args.child)
        print(
            json.dumps(
                measure(r["algo"], r["preset"], r["task"], r["steps"], r["seed"], r["overrides"])
            )
        )
        return
    if args.code is not None and not (args.code / "algorithms").is_dir():
        p.error(f"--code {args.code}: not a checkout of this project (no algorithms/ there)")
    sets = parse_settings(args.settings)
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from update_time import machine_line

    print(machine_line())
    print(
        f"# {args.parallel} processes at once, {args.threads} torch thread(s) each, "
        f"{args.steps} timed agent steps each, {args.rounds} rounds"
    )
    if args.code:
        print(f"# the first setting runs the checkout at {args.code}")
    print(
        "| algo | preset | setting | frames/s | ratio | s/step | render | env | act | update "
        "| replay |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    import numpy as np

    for algo in args.algo.split(","):
        args.algo_now = algo
        results: dict[str, list[dict]] = {name: [] for name, _, _ in sets}
        for _ in range(args.rounds):
            for i, (name, overrides, env_vars) in enumerate(sets):
                code = args.code if (i == 0 and args.code) else ROOT
                results[name] += run_set(args, name, overrides, env_vars, code)
        base = None
        for name, _, _ in sets:
            rows = results[name]
            med = {k: float(np.median([r[k] for r in rows])) for k in rows[0]}
            base = base or med["fps"]
            parts = " | ".join(f"{med[k] * 1e3:.0f} ms" for k in PARTS)
            print(
                f"| {algo} | {args.preset} | {name} | {med['fps']:.1f} | "
                f"{med['fps'] / base:.2f} | {med['s_per_step']:.3f} | {parts} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
