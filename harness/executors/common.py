"""What every executor shares: training one run and recording how it went."""

from __future__ import annotations

import sys
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from harness import store
from harness.runner import Run


@dataclass
class Counts:
    """How the runs of one command ended."""

    done: int = 0
    failed: int = 0
    busy: int = 0
    lost: int = 0
    """Slurm runs whose job left the queue without finishing or failing (resumable)."""
    failures: list[tuple[Path, str, str | None]] = field(default_factory=list)
    """(run folder, error, log path) per failed run."""
    peak: int = 0
    """The most runs that were training at once (local executor)."""

    def add(self, outcome: str, run: Run, error: str | None = None, log=None) -> None:
        if outcome == "done":
            self.done += 1
        elif outcome == "busy":
            self.busy += 1
        elif outcome == "lost":
            self.lost += 1
        else:
            self.failed += 1
            self.failures.append((run.path, error or "unknown error", str(log) if log else None))


def summary_line(counts: Counts, total: int, extra: str = "") -> str:
    busy = f", {counts.busy} skipped (in use by another process)" if counts.busy else ""
    lost = f", {counts.lost} lost (rerun to resume)" if counts.lost else ""
    return f"{counts.done} of {total} runs done, {counts.failed} failed{lost}{busy}{extra}"


def train_run(
    run: Run,
    *,
    executor: str,
    log: str | None,
    job_id: str | None = None,
    restart: int = 0,
    **train_kwargs,
) -> tuple[str, str | None]:
    """Trains `run`; returns ("done" | "stopped" | "failed" | "busy", the error of a failed
    run); "stopped": a `stop` request in train_kwargs was taken, after a checkpoint.

    The attempt is recorded in job.json; an exception is recorded as the run's failure
    (status.json, error.log) and does not escape, so the other runs go on. SystemExit and
    KeyboardInterrupt (a requeue, Ctrl-C) pass through and leave the run resumable, and so
    does a StoreWriteError (a full disk, a read-only folder), recorded as far as the folder
    takes it: the runs after this one could not be written either."""
    from harness.loop import train

    folder = store.RunFolder(run.path)
    try:
        with folder.lock():
            pass
    except store.RunBusy:
        return "busy", None
    store.make_folder(folder.path)
    folder.begin_attempt(executor, log, job_id, restart)
    outcome, error = "interrupted", None
    try:
        outcome = train(run.config, folder.path, **train_kwargs)
    except store.RunBusy:
        outcome = "busy"
    except Exception as err:
        outcome, error = "failed", f"{type(err).__name__}: {err}"
        trace = traceback.format_exc()
        if executor != "inline":  # the traceback goes to the run's log
            print(trace, file=sys.stderr, flush=True)
        folder.mark_failed(error, log or folder.error_file, trace)
        if isinstance(err, store.StoreWriteError):
            raise
    finally:
        try:
            folder.end_attempt(outcome, error)
        except OSError:
            pass  # a full disk must not hide the run's own outcome
    return outcome, error


def run_spec(
    spec: dict,
    *,
    executor: str,
    log: str | None,
    job_id: str | None = None,
    restart: int = 0,
    **train_kwargs,
) -> tuple[str, str | None]:
    """Rebuilds the run from `spec` (another process's `Run.spec()`) and trains it; a spec
    that no longer resolves here fails the run with the reason."""
    try:
        run = Run.from_spec(spec)
    except Exception as err:
        error = f"{type(err).__name__}: {err}"
        trace = traceback.format_exc()
        print(trace, file=sys.stderr, flush=True)
        store.RunFolder(Path(spec["path"])).mark_failed(error, log, trace)
        return "failed", error
    return train_run(
        run, executor=executor, log=log, job_id=job_id, restart=restart, **train_kwargs
    )
