"""The time of one SMuCo update at a preset's sizes, as the harness resolves it, on random
frames: the mean, median and fastest of `--updates` timed updates after 3 untimed ones.

Self-contained (it imports only the harness's resolve and the agent), so that an older
checkout's code can be timed by the same script, in alternate processes of one run:

    (cd OLD_CHECKOUT && PYTHONPATH=. python /path/to/benchmarks/smuco_preset_update.py --label old)
    python benchmarks/smuco_preset_update.py --label new

python benchmarks/smuco_preset_update.py [--preset cpu] [--set KEY=VALUE] [--updates 30]
                                         [--threads 1] [--label TEXT]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from algorithms.common.replay import Replay
from algorithms.smuco import SMuCoAgent
from harness.config import parse_overrides, resolve


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--preset", default="cpu")
    p.add_argument("--set", action="append", default=[], help="KEY=VALUE, as harness run's")
    p.add_argument("--updates", type=int, default=30)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--label", default="", help="a name for this code, printed first")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    sets = parse_overrides(args.set)
    cfg = resolve("smuco", "dmc/cartpole-swingup", 0, args.preset, overrides=sets).agent
    size, steps = cfg.render_size, cfg.seq_len + 6
    replay = Replay(10 * steps, cfg.frame_stack, steps, 1, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(2):
        replay.start_episode(rng.integers(0, 256, (1, 3, size, size), dtype=np.uint8))
        for t in range(steps):
            frame = rng.integers(0, 256, (1, 3, size, size), dtype=np.uint8)
            replay.add(rng.uniform(-1, 1, 1), 0.5, 1.0, frame, t == steps - 1)
    torch.manual_seed(0)
    agent = SMuCoAgent(cfg, (1, 3 * cfg.frame_stack, size, size), 1, torch.device("cpu"))
    for _ in range(3):
        agent.update(replay, 1)
    times = []
    for _ in range(args.updates):
        start = time.perf_counter()
        agent.update(replay, 1)
        times.append(time.perf_counter() - start)
    print(
        f"{args.label or 'this code'}: {args.preset} preset update, mean "
        f"{statistics.mean(times):.3f} s, median {statistics.median(times):.3f} s, fastest "
        f"{min(times):.3f} s over {args.updates}, {args.threads} thread(s)"
    )


if __name__ == "__main__":
    main()
