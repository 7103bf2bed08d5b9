"""Seconds per DrQ update, ours against the reference code's (denisyarats/drq), interleaved in
one process, on cartpole-shaped batches of the `paper` preset (84 px, 3 frames, 4 conv layers).

python benchmarks/reference_speed.py --reference PATH [--batch 128,512] [--threads 1,2]
    [--updates 6] [--settings "fp32:;cl:channels_last=true"]

PATH is a checkout of denisyarats/drq; nothing of it is part of this repository. Its `drq.py`
agent and `replay_buffer.py` buffer are imported from PATH as `benchmarks/reference_check.py`
imports them (hydra stood in); the buffer needs kornia (`pip install kornia`), which its
`sample` uses for the shift (replicate pad, random crop) of the observations, so its update
is timed with its augmentation, as ours is. Its buffer holds random frames; ours is a replay
of random frames (`update_time.random_replay`). Each row: one of our settings (`--set`
overrides, as in update_time.py) against the reference at the same batch and threads; ratio
= ours / reference (below 1: ours is faster). Medians over rounds of two updates.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import reference_check as rc  # noqa: E402
import update_time as ut  # noqa: E402

from harness.config import resolve  # noqa: E402

TASK = "dmc/cartpole-swingup"


def reference_buffer(path: Path, obs_shape, action_dim: int, capacity: int = 1000):
    try:
        import kornia  # noqa: F401
    except ImportError:
        raise SystemExit(
            "the reference's replay_buffer.py needs kornia: pip install kornia"
        ) from None
    sys.path.insert(0, str(path))
    import replay_buffer

    buffer = replay_buffer.ReplayBuffer(obs_shape, (action_dim,), capacity, 4, torch.device("cpu"))
    rng = np.random.default_rng(0)
    for _ in range(capacity):
        obs = rng.integers(0, 256, obs_shape, dtype=np.uint8)
        nxt = rng.integers(0, 256, obs_shape, dtype=np.uint8)
        buffer.add(obs, rng.uniform(-1, 1, action_dim), 0.5, nxt, False, False)
    return buffer


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--reference", type=Path, required=True)
    p.add_argument("--batch", default="128,512")
    p.add_argument("--threads", default="1,2")
    p.add_argument("--updates", type=int, default=6)
    p.add_argument("--settings", default="")
    args = p.parse_args()
    module, _ = rc.load_reference("drq", args.reference)
    settings = ut.parse_settings(args.settings)
    print(ut.machine_line())
    print(f"# reference: {args.reference.resolve()} at {rc.commit_of(args.reference)}")
    print("| batch | threads | setting | ours s/update | reference s/update | ours / reference |")
    print("|---|---|---|---|---|---|")
    for batch in map(int, args.batch.split(",")):
        base = resolve("drq", TASK, 0, "paper", overrides={"batch_size": str(batch)})
        replay, obs_shape, action_dim = ut.random_replay(base, TASK)
        ref_obs = (obs_shape[0] * obs_shape[1], *obs_shape[2:])
        buffer = reference_buffer(args.reference, ref_obs, action_dim)
        for threads in map(int, args.threads.split(",")):
            torch.set_num_threads(threads)
            torch.manual_seed(0)
            reference = rc.reference_agent("drq", module, base.agent, action_dim)
            ours = []
            for name, overrides in settings:
                cfg = resolve(
                    "drq", TASK, 0, "paper", overrides={"batch_size": str(batch)} | overrides
                )
                ours.append((name, ut.make_agent(cfg, obs_shape, action_dim, torch.device("cpu"))))
            logger = rc.RecordingLogger()
            for step in (1, 2):  # warm-up
                reference.update(buffer, logger, step)
                for _, agent in ours:
                    agent.update(replay, step)
            times = {"reference": [], **{name: [] for name, _ in ours}}
            for r in range(max(1, args.updates // 2)):
                steps = (3 + 2 * r, 4 + 2 * r)
                start = time.perf_counter()
                for step in steps:
                    reference.update(buffer, logger, step)
                times["reference"].append((time.perf_counter() - start) / 2)
                for name, agent in ours:
                    start = time.perf_counter()
                    for step in steps:
                        agent.update(replay, step)
                    times[name].append((time.perf_counter() - start) / 2)
            ref = float(np.median(times["reference"]))
            for name, _ in ours:
                mine = float(np.median(times[name]))
                print(
                    f"| {batch} | {threads} | {name} | {mine:.3f} | {ref:.3f} | {mine / ref:.2f} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
