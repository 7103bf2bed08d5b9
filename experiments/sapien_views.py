"""The SAPIEN task's three cameras on one state, side by side: docs/sapien-views.png.

python experiments/sapien_views.py [--seed 0] [--size 192] [--steps 0] [--out docs/sapien-views.png]
python experiments/sapien_views.py --visibility 100 [--size 84]

The state is the first of the episode that `--seed` starts (after `--steps` random actions).
With `--visibility N` it draws nothing and prints, per camera, the share of N episodes
(seeds 0 .. N-1) whose first frame shows the goal: pixels of its pure green, as
tests/test_sapien.py counts them.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tasks import make_env  # noqa: E402
from tasks.sapien import CAMERA_POSES  # noqa: E402

NAMES = {"u": "upward", "h": "horizontal", "d": "diagonal"}


def shows_goal(view: np.ndarray) -> bool:
    """Whether one (3, H, W) frame has a pixel of the goal's colour (pure green, shaded)."""
    r, g, b = view.astype(int)
    return bool(((g > 100) & (r < g // 2) & (b < g // 2)).any())


def visibility(size: int, episodes: int) -> None:
    env = make_env("sapien/basic_manipulation-uhd", seed=0, render_size=size, frame_stack=1)
    seen = np.array([[shows_goal(v) for v in env.reset(seed=s)[0]] for s in range(episodes)])
    print(f"first frames showing the goal, {episodes} seeds, {size} px:")
    for uid, share in zip(env.cameras, seen.mean(0)):
        print(f"  {uid}: {share:.0%}")
    print(f"  every camera: {seen.all(1).mean():.0%}; none: {(~seen.any(1)).mean():.0%}")


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", type=int, default=192, help="image side in pixels")
    p.add_argument("--steps", type=int, default=0, help="random actions before the picture")
    p.add_argument("--out", type=Path, default=Path("docs/sapien-views.png"))
    p.add_argument("--visibility", type=int, metavar="N", help="count goal sightings instead")
    args = p.parse_args()
    if args.visibility:
        visibility(args.size, args.visibility)
        return
    env = make_env(
        "sapien/basic_manipulation-uhd", seed=args.seed, render_size=args.size, frame_stack=1
    )
    obs, _ = env.reset()
    rng = np.random.default_rng(args.seed)
    for _ in range(args.steps):
        obs, *_ = env.step(rng.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32))
    fig, axes = plt.subplots(1, len(env.cameras), figsize=(3.2 * len(env.cameras), 3.7))
    for ax, uid, view in zip(axes, env.cameras, obs):
        eye, target, up = CAMERA_POSES[uid]
        ax.imshow(view.transpose(1, 2, 0))
        ax.set_title(f"{uid}: {NAMES[uid]}\neye {eye}, target {target}, up {up}", fontsize=7)
        ax.axis("off")
    fig.suptitle(f"sapien/basic_manipulation: one state, seed {args.seed}", fontsize=10)
    fig.tight_layout()
    fig.savefig(args.out, dpi=100)
    print(f"wrote {args.out}")
    env.close()


if __name__ == "__main__":
    main()
