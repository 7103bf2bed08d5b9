"""Evaluation return of the uniform random policy, the floor the learning evidence is read against.

python experiments/random_policy.py [--task dmc/cartpole-swingup] [--episodes 20] [--out CSV]
    [--zero]

With --out it writes one row per episode (task, episode, return): `harness validate` reads the
committed results/reference/random-policy/<suite>/<task>.csv as the band a learning curve must
leave. Where the environment reports success (SAPIEN), it also prints the share of episodes
that succeed at some step and at their last step, as eval.csv's `success_once` and
`success_at_end` count them. `--zero` plays the action 0 instead: on SAPIEN the arm holds
still where it starts, a policy that does nothing (and scores above the random one, which
flails the arm away from the cube).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from harness.aggregate.references import write_returns  # noqa: E402
from tasks import make_env  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--task", default="dmc/cartpole-swingup")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, help="CSV of the episode returns (task, episode, return)")
    p.add_argument(
        "--zero",
        action="store_true",
        help="act with the action 0 instead (on SAPIEN: hold every joint where it is)",
    )
    args = p.parse_args()
    env = make_env(args.task, seed=args.seed, render_size=16, frame_stack=1)
    rng = np.random.default_rng(args.seed)
    returns, once, at_end = [], [], []
    for k in range(args.episodes):
        env.reset(seed=args.seed * 1000 + k)
        total, done, success = 0.0, False, []
        while not done:
            if args.zero:
                action = np.zeros(env.action_space.shape)
            else:
                action = rng.uniform(-1.0, 1.0, env.action_space.shape)
            _, reward, terminated, truncated, info = env.step(action)
            total += reward
            done = terminated or truncated
            if "success" in info:
                success.append(bool(info["success"]))
        returns.append(total)
        if success:
            once.append(any(success))
            at_end.append(success[-1])
    name = "zero-action" if args.zero else "uniform random"
    report(args.task, name, returns, once, at_end, args.out)


def report(task: str, name: str, returns, once, at_end, out: Path | None) -> None:
    """Prints the returns' statistics and, where the task reports success (`once` and `at_end`
    not empty), the success rates; with `out`, writes the returns as `harness validate` reads
    them."""
    r = np.array(returns)
    print(
        f"{task}: {name} policy, {len(r)} episodes: "
        f"mean {r.mean():.1f}, std {r.std(ddof=1):.1f}, min {r.min():.1f}, max {r.max():.1f}"
    )
    if once:
        print(f"success at some step {np.mean(once):.2f}, at the last step {np.mean(at_end):.2f}")
    if out:
        write_returns(out, task, returns)
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
