"""The inline executor: the runs one after another in this process."""

from __future__ import annotations

import sys

from harness import store
from harness.executors.common import Counts, train_run
from harness.runner import Run


def run_inline(runs: list[Run], **train_kwargs) -> Counts:
    """Trains the unfinished `runs` in order; a failed run does not stop the others."""
    counts = Counts()
    for i, run in enumerate(runs, 1):
        folder = store.RunFolder(run.path)
        if folder.is_done():
            counts.add("done", run)
            continue
        print(f"[{i}/{len(runs)}] {run.label}", file=sys.stderr, flush=True)
        outcome, error = train_run(run, executor="inline", log=None, **train_kwargs)
        if outcome == "busy":
            print(f"skipped: {run.path} is being trained by another process", file=sys.stderr)
        elif outcome == "failed":
            print(f"failed: {run.path}: {error}", file=sys.stderr)
        counts.add(outcome, run, error, folder.log())
    return counts
