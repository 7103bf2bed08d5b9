"""Synthetic result folders in the results-store layout, for tests and for trying the
aggregation commands without training anything.

`write_run` writes one run folder (config.json, eval.csv, status.json) from given returns;
`write_demo` writes a small store with several algorithms, tasks, seeds, an ablation sweep,
a failed run and a half-written CSV. `python tests/synthetic.py DIR` runs `write_demo`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from algorithms.smuco import SMuCoConfig
from harness.aggregate.plots import ABLATION_KEYS
from tasks import DMC_RANGE

SMUCO_DEFAULTS = {k: v for k, v in dataclasses.asdict(SMuCoConfig()).items() if k in ABLATION_KEYS}
"""The ablation keys of a plain SMuCo run, at SMuCoConfig's defaults (the paper's)."""


def write_run(
    root: Path,
    algo: str,
    task: str,
    seed: int,
    evaluations: Mapping[int, Sequence[float]],
    *,
    variant: str = "",
    agent: Mapping[str, Any] | None = None,
    state: str | None = "done",
    error: str | None = None,
    frames_total: int | None = None,
    eval_every: int | None = None,
    eval_episodes: int | None = None,
    return_range: Sequence[float] | None = None,
    folder: str | None = None,
    half_line: str | None = None,
) -> Path:
    """Write one run folder under `root` and return its path.

    `evaluations` maps a frame count to that evaluation's episode returns. `state` None
    writes no status.json; `half_line` is appended to eval.csv with no line end, as an
    interrupted writer leaves it.
    """
    suite, name = task.split("/", 1)
    frames = sorted(evaluations)
    if return_range is None and suite == "dmc":
        return_range = DMC_RANGE
    config: dict[str, Any] = {
        "algo": algo,
        "task": task,
        "suite": suite,
        "seed": seed,
        "preset": "synthetic",
        "variant": variant,
        "train": {
            "frames": frames_total or (frames[-1] if frames else 0),
            "eval_every_frames": eval_every or (frames[1] - frames[0] if len(frames) > 1 else 0),
            "eval_episodes": eval_episodes
            or max((len(v) for v in evaluations.values()), default=0),
        },
        "agent": dict(agent or {}),
    }
    if return_range is not None:
        config["return_range"] = list(return_range)
    label = folder or (algo if not variant else f"{algo}_{variant.replace('=', '')}")
    path = root / label / suite / name / f"seed_{seed}"
    path.mkdir(parents=True, exist_ok=True)
    (path / "config.json").write_text(json.dumps(config, indent=2))
    lines = ["frame,episode,return,length"]
    for frame in frames:
        lines += [f"{frame},{k},{float(r)!r},1000" for k, r in enumerate(evaluations[frame])]
    text = "\n".join(lines) + "\n" + (half_line or "")
    (path / "eval.csv").write_text(text)
    if state is not None:
        done = frames[-1] if frames else 0
        status = {
            "state": state,
            "error": error,
            "frames_done": done,
            "frames_total": config["train"]["frames"],
        }
        (path / "status.json").write_text(json.dumps(status))
    return path


def _curve(rng: np.random.Generator, frames: list[int], cap: float, episodes: int):
    """Returns that rise towards `cap`, with episode noise, clipped to [0, 1000]."""
    out = {}
    for frame in frames:
        level = cap * (1 - np.exp(-frame / 40_000))
        out[frame] = list(np.clip(level + rng.normal(0, 30, episodes), 0, 1000).round(1))
    return out


def write_demo(root: Path, seed: int = 0) -> Path:
    """A small store: 3 algorithms x 3 tasks x 3 seeds, SMuCo sweeps over T and V on
    walker-walk, one failed run and one running run with a half-written last line."""
    rng = np.random.default_rng(seed)
    frames = list(range(0, 100_001, 10_000))
    caps = {"drq": 600.0, "rad": 500.0, "smuco": 750.0}
    tasks = {"dmc/walker-walk": 1.0, "dmc/cheetah-run": 0.8, "sapien/basic_manipulation-uh": 0.3}
    for algo, cap in caps.items():
        agent = SMUCO_DEFAULTS if algo == "smuco" else {}
        for task, scale in tasks.items():
            sapien = task.startswith("sapien/")
            for k in range(3):
                write_run(
                    root,
                    algo,
                    task,
                    k,
                    _curve(rng, frames, cap * scale, 5),
                    agent=agent,
                    return_range=[0, 1000] if sapien else None,
                )
    for key, values in (("seq_len", (5, 15)), ("num_views", (2, 5))):
        for value in values:
            agent = {**SMUCO_DEFAULTS, key: value}
            for k in range(2):
                write_run(
                    root,
                    "smuco",
                    "dmc/walker-walk",
                    k,
                    _curve(rng, frames, 700.0 + value, 5),
                    variant=f"{key}={value}",
                    agent=agent,
                )
    write_run(
        root,
        "drq",
        "dmc/walker-walk",
        3,
        _curve(rng, frames[:4], 600.0, 5),
        state="failed",
        error="RuntimeError: CUDA out of memory",
        frames_total=100_000,
    )
    write_run(
        root,
        "rad",
        "dmc/walker-walk",
        3,
        _curve(rng, frames[:7], 500.0, 5),
        state="running",
        frames_total=100_000,
        half_line="70000,0,41",
    )
    return root


def main(argv: list[str] | None = None) -> int:
    """Write the demo store to the folder given on the command line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dir", metavar="DIR", type=Path, help="folder to write the store into")
    parser.add_argument("--seed", type=int, default=0, help="seed of the synthetic returns")
    args = parser.parse_args(argv)
    print(f"wrote a demo results store to {write_demo(args.dir, args.seed)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
