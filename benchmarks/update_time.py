"""Seconds per agent update, per algorithm and preset, on a replay of random frames, and
the floating-point operations of one update (matmuls and convolutions, forward and backward,
as torch.utils.flop_counter counts them), and for agents with a pretraining phase (PI-SAC,
SLAC) the seconds per pretraining update.

python benchmarks/update_time.py [--algo drq,rad] [--preset cpu,paper] [--threads 1,2]
    [--task dmc/cartpole-swingup] [--device cpu]

The replay holds random frames of the task's shape: its views (a SAPIEN setting's cameras)
and action size come from one environment made for it.
"""

from __future__ import annotations

import argparse
import platform
import time
from functools import cache

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from algorithms import ALGORITHMS
from algorithms.common.replay import Replay
from harness.config import resolve
from tasks import TASKS, make_env


@cache
def task_shape(task: str, size: int, stack: int) -> tuple[tuple[int, ...], int]:
    """The task's observation shape (views, 3 * stack, size, size) and action size (one
    environment made per task and size: a SAPIEN one takes seconds)."""
    env = make_env(task, seed=0, render_size=size, frame_stack=stack)
    obs_shape, action_dim = env.observation_space.shape, env.action_space.shape[0]
    env.close()
    return obs_shape, action_dim


def bench(algo: str, preset: str, threads: int, updates: int, task: str, device: str) -> dict:
    torch.set_num_threads(threads)
    cfg = resolve(algo, task, 0, preset)
    agent_cfg = cfg.agent
    size, stack = agent_cfg.render_size, agent_cfg.frame_stack
    obs_shape, action_dim = task_shape(task, size, stack)
    views = obs_shape[0]
    steps = TASKS[task].episode_frames // cfg.action_repeat
    replay = Replay(agent_cfg.replay_capacity, stack, steps, action_dim, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(4):
        replay.start_episode(rng.integers(0, 256, (views, 3, size, size), dtype=np.uint8))
        for t in range(steps):
            frame = rng.integers(0, 256, (views, 3, size, size), dtype=np.uint8)
            replay.add(rng.uniform(-1, 1, action_dim), 0.5, 1.0, frame, t == steps - 1)
    agent = ALGORITHMS[algo].agent(agent_cfg, obs_shape, action_dim, torch.device(device))
    for step in range(1, 4):  # warm-up
        agent.update(replay, step)
    start = time.perf_counter()
    for step in range(4, 4 + updates):
        agent.update(replay, step)
    if device == "cuda":
        torch.cuda.synchronize()
    per_update = (time.perf_counter() - start) / updates
    per_pretrain = None
    if getattr(agent_cfg, "pretrain_updates", 0) and hasattr(agent, "pretrain"):
        start = time.perf_counter()
        for i in range(updates):
            agent.pretrain(replay, i)
        if device == "cuda":
            torch.cuda.synchronize()
        per_pretrain = (time.perf_counter() - start) / updates
    with FlopCounterMode(display=False) as counter:
        agent.update(replay, 4 + updates)
    return {
        "algo": algo,
        "preset": preset,
        "threads": threads,
        "batch": agent_cfg.batch_size,
        "image": size,
        "s_per_update": per_update,
        "s_per_pretrain": per_pretrain,
        "gflop": counter.get_total_flops() / 1e9,
    }


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--algo", default="drq,rad")
    p.add_argument("--preset", default="cpu")
    p.add_argument("--threads", default="1,2")
    p.add_argument("--updates", type=int, default=20)
    p.add_argument("--task", default="dmc/cartpole-swingup")
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    args = p.parse_args()
    if args.device == "cuda" and not torch.cuda.is_available():
        p.error("--device cuda: torch finds no CUDA device here (use --device cpu)")
    print(
        f"# {platform.processor() or platform.machine()}, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads available"
    )
    print(
        "| algo | preset | threads | batch | render px | s/update | GFLOP/update | s/pretraining update |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for preset in args.preset.split(","):
        for algo in args.algo.split(","):
            for threads in map(int, args.threads.split(",")):
                r = bench(algo, preset, threads, args.updates, args.task, args.device)
                pretrain = "-" if r["s_per_pretrain"] is None else f"{r['s_per_pretrain']:.4f}"
                print(
                    f"| {r['algo']} | {r['preset']} | {r['threads']} | {r['batch']} | {r['image']} | "
                    f"{r['s_per_update']:.4f} | {r['gflop']:.1f} | {pretrain} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
