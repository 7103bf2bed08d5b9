"""`harness status DIR [--watch [SECONDS]]`: one line per run and a summary.

Every run is read through `store.records` (the run folders and the sweep manifest, which also
names the runs that have not started), so this command, the executors and the aggregation
agree on each folder's state (the states are listed in harness/store/folder.py). When some run
was submitted to Slurm and Slurm's commands are here, the queue is asked which jobs it still
knows: a run whose job it no longer knows, and that neither finished nor failed, is `lost`.
"""

from __future__ import annotations

import os
import shutil
import sys
import time
from pathlib import Path

from harness import store
from harness.errors import UserError


def _slurm_jobs(root: Path) -> set[str] | None:
    """The job ids Slurm still knows, when a run of `root` went to Slurm; else None."""
    slurm_runs = [
        f for f in store.find_runs(root) if (f.job().get("executor") or "") == "slurm"
    ] or [e for e in store.read_manifest(root).values() if e.get("executor") == "slurm"]
    if not slurm_runs or shutil.which("squeue") is None:
        return None
    from harness.executors.slurm import active_jobs

    try:
        return set(active_jobs())
    except (RuntimeError, OSError):
        return None


def collect(root: Path) -> list[store.RunRecord]:
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"{root}: no such folder")
    runs = store.records(root, _slurm_jobs(root))
    return sorted(
        runs, key=lambda r: (r.algo, r.variant, r.task, r.seed if r.seed is not None else -1)
    )


def _shown(path: str | None) -> str:
    if not path:
        return "-"
    try:
        return os.path.relpath(path) if Path(path).resolve().is_relative_to(Path.cwd()) else path
    except ValueError:
        return path


def render(runs: list[store.RunRecord], root: Path) -> str:
    if not runs:
        return f"no runs under {root}"
    header = ("algorithm", "task", "seed", "state", "frames", "return", "log")
    rows = [header]
    for r in runs:
        frames = f"{r.frames_done if r.frames_done is not None else 0}/{r.frames_total or '?'}"
        ret = f"{r.last_return:.1f}" if r.last_return is not None else "-"
        algo = f"{r.algo}@{r.variant}" if r.variant else r.algo
        seed = str(r.seed) if r.seed is not None else "?"
        rows.append((algo, r.task, seed, r.state, frames, ret, _shown(r.log)))
    widths = [max(len(row[i]) for row in rows) for i in range(len(header) - 1)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths)) + "  " + row[-1] for row in rows]
    lines = [line.rstrip() for line in lines]
    for r in runs:
        if r.state in ("failed", "lost", "broken"):
            lines.append(f"{r.state}: {_shown(str(r.path))}: {r.error or 'no error recorded'}")
    lines.append(summary(runs))
    return "\n".join(lines)


def summary(runs: list[store.RunRecord]) -> str:
    states = [r.state for r in runs]
    parts = [f"{states.count(s)} {s}" for s in store.STATES if states.count(s)]
    return f"{len(runs)} runs: " + ", ".join(parts)


def show(root: Path, watch: float | None) -> int:
    if watch is None:
        print(render(collect(root), root))
        return 0
    if watch <= 0:
        raise UserError(f"--watch {watch:g}: the refresh interval must be > 0 seconds")
    ended = ", ".join(store.ENDED)
    try:
        while True:
            runs = collect(root)
            if sys.stdout.isatty():
                print("\033[H\033[2J", end="")
            print(f"{store.now()}  refreshing every {watch:g} s until every run is {ended}")
            print(render(runs, root), flush=True)
            if runs and all(r.state in store.ENDED for r in runs):
                return 0
            time.sleep(watch)
    except KeyboardInterrupt:
        return 0
