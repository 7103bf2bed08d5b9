"""The local executor: runs in parallel on this machine, never more than `workers` at once.

Each run is its own process (`python -m harness.executors.worker`, the run spec on stdin) whose stdout
and stderr go to `<run>/run.log`. This is a bounded pool of our own: submitit's local
executor starts every job at once. A worker that dies (kill -9, out of memory) leaves its
run marked failed with the signal; the next `harness run` resumes it from its checkpoint.
Workers die with this process (Linux), so an interrupted sweep leaves no orphans behind.
While they train, one progress line per running run (`progress.Progress`) shows all of them.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import deque
from pathlib import Path

from harness import store
from harness.executors.common import Counts
from harness.executors.progress import Progress
from harness.executors.worker import EXIT_BUSY, EXIT_DONE
from harness.runner import Run

ROOT = Path(__file__).resolve().parents[2]
POLL_SECONDS = 0.2


def cpu_cores() -> int:
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def default_workers(threads: int) -> int:
    """CPU cores // threads per run (one thread per run when --threads is 0)."""
    return max(1, cpu_cores() // max(threads, 1))


def threads_per_run(threads: int, workers: int) -> int:
    """--threads, or the cores shared out between the workers when it is 0 (torch's default
    would give every worker all cores)."""
    return threads if threads > 0 else max(1, cpu_cores() // workers)


def _exit_text(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def run_local(
    runs: list[Run], workers: int, progress: Progress | None = None, **train_kwargs
) -> Counts:
    """Trains the unfinished `runs`, at most `workers` processes at once, showing their
    `progress` (none when None)."""
    progress = progress or Progress(enabled=False)
    counts = Counts()
    queue: deque[Run] = deque()
    for run in runs:
        if store.RunFolder(run.path).is_done():
            counts.add("done", run)
        else:
            queue.append(run)
    todo = len(queue)
    env = os.environ | {
        "HARNESS_PARENT_PID": str(os.getpid()),
        "PYTHONUNBUFFERED": "1",
        "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])),
    }
    env.setdefault("MUJOCO_GL", "egl")
    active: dict[subprocess.Popen, Run] = {}
    started = 0
    try:
        while queue or active:
            while queue and len(active) < workers:
                run = queue.popleft()
                started += 1
                active[_start(run, env, train_kwargs)] = run
                progress.say(
                    f"[{started}/{todo}] started {run.label} (log: {run.path / 'run.log'})"
                )
            counts.peak = max(counts.peak, len(active))
            time.sleep(POLL_SECONDS)
            for proc in [p for p in active if p.poll() is not None]:
                run = active.pop(proc)
                outcome, error = _finish(run, proc.returncode)
                counts.add(outcome, run, error, run.path / "run.log")
                text = f": {error}" if error else ""
                progress.say(f"{outcome}: {run.label}{text}")
            progress.show([run.path for run in active.values()])
    except KeyboardInterrupt:
        _stop(active)
        raise
    finally:
        progress.close()
    return counts


def _start(run: Run, env: dict, train_kwargs: dict) -> subprocess.Popen:
    run.path.mkdir(parents=True, exist_ok=True)
    log = run.path / "run.log"
    request = {"spec": run.spec(), "options": {"log": str(log.resolve()), "train": train_kwargs}}
    with open(log, "ab") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "harness.executors.worker"],
            stdin=subprocess.PIPE,
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
        )
    assert proc.stdin is not None
    proc.stdin.write(json.dumps(request).encode())
    proc.stdin.close()
    return proc


def _finish(run: Run, code: int) -> tuple[str, str | None]:
    if code == EXIT_DONE:
        return "done", None
    if code == EXIT_BUSY:
        return "busy", None
    folder = store.RunFolder(run.path)
    status = folder.status()
    if status.get("state") == "failed" and status.get("error"):
        return "failed", status["error"]
    error = f"worker {_exit_text(code)}"
    folder.mark_failed(error, folder.run_log)
    return "failed", error


def _stop(active: dict[subprocess.Popen, Run]) -> None:
    for proc in active:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    deadline = time.monotonic() + 30
    for proc in active:
        try:
            proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
