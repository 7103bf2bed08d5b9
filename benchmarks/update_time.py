"""Seconds per agent update, per algorithm, preset and setting, on a replay of random frames,
and the floating-point operations of one update (matmuls and convolutions, forward and
backward, as torch.utils.flop_counter counts them), and for agents with a pretraining phase
(PI-SAC, SLAC) the seconds per pretraining update.

python benchmarks/update_time.py [--algo drq,rad] [--preset cpu,paper] [--threads 1,2]
    [--task dmc/cartpole-swingup] [--device cpu] [--updates N]
    [--settings "fp32:;cl:channels_last=true;cl+fused:channels_last=true,fused_augs=true"]
    [--crop]

`--settings`: named sets of `--set` overrides (`name:key=value,key=value`, sets separated by
';'), each an agent of its own on the same replay; their updates are timed interleaved, in
rounds of two, in one process, and each row's ratio is to the first set's time. A set naming
a key the algorithm lacks is left out of its rows. `--crop` adds a table of the random crop on
each preset's batch: one slice per image (the CPU path) against one gather (the GPU path).

The replay holds random frames of the task's shape: its views (a SAPIEN setting's cameras)
and action size come from one environment made for it. The first line names the processor,
its vector extensions and torch.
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
from algorithms.common import compute
from algorithms.common.augment import crop_gather, crop_slices
from algorithms.common.replay import Replay
from harness.config import TrainConfig, field_types, parse_overrides, resolve
from tasks import TASKS, make_env


@cache
def task_shape(task: str, size: int, stack: int) -> tuple[tuple[int, ...], int]:
    """The task's observation shape (views, 3 * stack, size, size) and action size (one
    environment made per task and size: a SAPIEN one takes seconds)."""
    env = make_env(task, seed=0, render_size=size, frame_stack=stack)
    obs_shape, action_dim = env.observation_space.shape, env.action_space.shape[0]
    env.close()
    return obs_shape, action_dim


def random_replay(cfg, task: str, episodes: int = 4) -> tuple[Replay, tuple[int, ...], int]:
    """A replay of `episodes` whole episodes of random frames, actions and rewards in the
    task's shape at `cfg`'s (a resolved config's) image size and frame stack."""
    agent_cfg = cfg.agent
    size, stack = agent_cfg.render_size, agent_cfg.frame_stack
    obs_shape, action_dim = task_shape(task, size, stack)
    views = obs_shape[0]
    steps = TASKS[task].episode_frames // cfg.action_repeat
    replay = Replay(agent_cfg.replay_capacity, stack, steps, action_dim, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(episodes):
        replay.start_episode(rng.integers(0, 256, (views, 3, size, size), dtype=np.uint8))
        for t in range(steps):
            frame = rng.integers(0, 256, (views, 3, size, size), dtype=np.uint8)
            replay.add(rng.uniform(-1, 1, action_dim), 0.5, 1.0, frame, t == steps - 1)
    return replay, obs_shape, action_dim


def make_agent(cfg, obs_shape, action_dim: int, device: torch.device):
    """The algorithm's agent for a resolved config, its compute settings applied as the
    training loop applies them."""
    agent = ALGORITHMS[cfg.algo].agent(cfg.agent, obs_shape, action_dim, device)
    compute.configure(agent, device, **compute.run_settings(cfg.train))
    return agent


def parse_settings(text: str) -> list[tuple[str, dict[str, str]]]:
    """'name:k=v,k=v;name2:...' -> [(name, {k: v})]; an empty set is the preset as it is."""
    out = []
    for part in filter(None, (p.strip() for p in text.split(";"))):
        name, _, pairs = part.partition(":")
        out.append((name.strip(), parse_overrides([p for p in pairs.split(",") if p.strip()])))
    return out or [("preset", {})]


def _sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def bench(
    algo: str,
    preset: str,
    threads: int,
    updates: int,
    task: str,
    device: str,
    settings: list[tuple[str, dict[str, str]]],
) -> list[dict]:
    torch.set_num_threads(threads)
    dev = torch.device(device)
    keys = {*field_types(TrainConfig), *field_types(ALGORITHMS[algo].config)}
    runs = []
    for name, overrides in settings:
        if not set(overrides) <= keys:
            continue
        cfg = resolve(algo, task, 0, preset, overrides=overrides)
        replay, obs_shape, action_dim = random_replay(cfg, task)
        torch.manual_seed(0)
        agent = make_agent(cfg, obs_shape, action_dim, dev)
        start = time.perf_counter()
        for step in range(1, 4):  # warm-up (and compilation)
            agent.update(replay, step)
        _sync(device)
        runs.append(
            {
                "name": name,
                "cfg": cfg,
                "agent": agent,
                "replay": replay,
                "warmup": time.perf_counter() - start,
                "times": [],
            }
        )
    # Interleaved rounds of two updates (an even and an odd step: the actor's cadence).
    for r in range(max(1, updates // 2)):
        for run in runs:
            start = time.perf_counter()
            for step in (4 + 2 * r, 5 + 2 * r):
                run["agent"].update(run["replay"], step)
            _sync(device)
            run["times"].append((time.perf_counter() - start) / 2)
    rows = []
    for run in runs:
        agent, replay, agent_cfg = run["agent"], run["replay"], run["cfg"].agent
        per_pretrain = None
        if getattr(agent_cfg, "pretrain_updates", 0) and hasattr(agent, "pretrain"):
            start = time.perf_counter()
            for i in range(updates):
                agent.pretrain(replay, i)
            _sync(device)
            per_pretrain = (time.perf_counter() - start) / updates
        gflop = None
        if not run["cfg"].train.compile:  # the counter does not see inside compiled code
            with FlopCounterMode(display=False) as counter:
                agent.update(replay, 4 + updates)
            gflop = counter.get_total_flops() / 1e9
        rows.append(
            {
                "algo": algo,
                "preset": preset,
                "setting": run["name"],
                "threads": threads,
                "batch": agent_cfg.batch_size,
                "image": agent_cfg.render_size,
                "s_per_update": float(np.median(run["times"])),
                "warmup": run["warmup"],
                "s_per_pretrain": per_pretrain,
                "gflop": gflop,
            }
        )
    return rows


def crop_table(presets: list[str], repeats: int = 20) -> None:
    """The random crop of each image-augmenting preset's batch, both paths, one process."""
    print(
        "\n| algo | preset | images | from px | to px | slices ms | gather ms | gather / slices |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for preset in presets:
        for algo in ("drq", "rad"):
            a = resolve(algo, "dmc/cartpole-swingup", 0, preset).agent
            n = a.batch_size  # one call: a batch of observations
            if algo == "drq":
                src, size = a.render_size + 2 * a.pad, a.render_size
            else:
                src, size = a.render_size, a.image_size
            flat = torch.rand(n, 3 * a.frame_stack, src, src)
            oy = torch.randint(0, src - size + 1, (n,))
            ox = torch.randint(0, src - size + 1, (n,))
            times = {"slices": [], "gather": []}
            for _ in range(repeats):
                for name, fn in (("slices", crop_slices), ("gather", crop_gather)):
                    start = time.perf_counter()
                    fn(flat, oy, ox, size)
                    times[name].append(time.perf_counter() - start)
            s, g = (float(np.median(times[k])) * 1e3 for k in ("slices", "gather"))
            print(f"| {algo} | {preset} | {n} | {src} | {size} | {s:.2f} | {g:.2f} | {g / s:.2f} |")


def machine_line() -> str:
    flags = ""
    try:
        with open("/proc/cpuinfo") as f:
            words = next(line for line in f if line.startswith("flags")).split()
        wanted = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")
        flags = " ".join(w for w in wanted if w in words)
    except (OSError, StopIteration):
        pass
    name = platform.processor() or platform.machine()
    return (
        f"# {name}; flags: {flags or 'none of avx2/avx512/amx'}; torch {torch.__version__} "
        f"({torch.backends.cpu.get_cpu_capability()}); {torch.get_num_threads()} threads available"
    )


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--algo", default="drq,rad")
    p.add_argument("--preset", default="cpu")
    p.add_argument("--threads", default="1,2")
    p.add_argument("--updates", type=int, default=20)
    p.add_argument("--task", default="dmc/cartpole-swingup")
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    p.add_argument("--settings", default="", help="name:key=value,...;name2:... (see above)")
    p.add_argument("--crop", action="store_true", help="add the crop's two paths, timed")
    args = p.parse_args()
    if args.device == "cuda" and not torch.cuda.is_available():
        p.error("--device cuda: torch finds no CUDA device here (use --device cpu)")
    settings = parse_settings(args.settings)
    print(machine_line())
    print(
        "| algo | preset | setting | threads | batch | render px | s/update | ratio | "
        "first 3 updates s | GFLOP/update | s/pretraining update |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for preset in args.preset.split(","):
        for algo in args.algo.split(","):
            for threads in map(int, args.threads.split(",")):
                rows = bench(algo, preset, threads, args.updates, args.task, args.device, settings)
                base = rows[0]["s_per_update"]
                for r in rows:
                    pretrain = "-" if r["s_per_pretrain"] is None else f"{r['s_per_pretrain']:.4f}"
                    gflop = "-" if r["gflop"] is None else f"{r['gflop']:.1f}"
                    print(
                        f"| {r['algo']} | {r['preset']} | {r['setting']} | {r['threads']} | "
                        f"{r['batch']} | {r['image']} | {r['s_per_update']:.4f} | "
                        f"{r['s_per_update'] / base:.2f} | {r['warmup']:.1f} | {gflop} | {pretrain} |",
                        flush=True,
                    )
    if args.crop:
        crop_table(args.preset.split(","))


if __name__ == "__main__":
    main()
