"""The inline executor: the runs one after another in this process, each with its progress
line (`progress.Progress`, on stderr)."""

from __future__ import annotations

import sys

from harness import store
from harness.executors.common import Counts, train_run
from harness.executors.progress import Progress
from harness.runner import Run


def run_inline(runs: list[Run], progress: Progress | None = None, **train_kwargs) -> Counts:
    """Trains the unfinished `runs` in order, showing their `progress` (none when None); a
    failed run does not stop the others."""
    progress = progress or Progress(sys.stderr, enabled=False)
    counts = Counts()
    for i, run in enumerate(runs, 1):
        folder = store.RunFolder(run.path)
        if folder.is_done():
            counts.add("done", run)
            continue
        progress.say(f"[{i}/{len(runs)}] {run.label}")
        with progress.follow([run.path]):
            outcome, error = train_run(run, executor="inline", log=None, **train_kwargs)
        if outcome == "busy":
            progress.say(f"skipped: {run.path} is being trained by another process")
        elif outcome == "failed":
            progress.say(f"failed: {run.path}: {error}")
        counts.add(outcome, run, error, folder.log())
    return counts
