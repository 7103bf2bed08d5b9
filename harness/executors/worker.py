"""`python -m harness.executors.worker`: the process the local executor starts for each run.

It reads a request (`{"spec": Run.spec(), "options": {...}}`) as JSON on stdin, trains the
run through `common.run_spec` and exits 0 (done), 1 (failed) or 75 (busy: another process
holds the run). Its stdout and stderr are the run's `run.log`.
"""

from __future__ import annotations

import json
import os
import socket
import sys

from harness.executors.common import run_spec
from harness.store import StoreWriteError, now

EXIT_DONE, EXIT_FAILED, EXIT_BUSY = 0, 1, 75


def _die_with_parent() -> None:
    """Linux: this process is killed when the executor that started it dies."""
    parent = os.environ.get("HARNESS_PARENT_PID")
    if not parent or not sys.platform.startswith("linux"):
        return
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except OSError:
        return
    if os.getppid() != int(parent):
        os._exit(EXIT_FAILED)


def main() -> int:
    _die_with_parent()
    request = json.loads(sys.stdin.read())
    spec, options = request["spec"], request["options"]
    print(f"=== {now()}: {spec['path']} on {socket.gethostname()} pid {os.getpid()}", flush=True)
    try:
        outcome, _ = run_spec(spec, executor="local", log=options.get("log"), **options["train"])
    except StoreWriteError as err:  # recorded in the run folder as far as it takes writes
        print(f"=== {now()}: failed: {err}", flush=True)
        return EXIT_FAILED
    print(f"=== {now()}: {outcome}", flush=True)
    return {"done": EXIT_DONE, "busy": EXIT_BUSY}.get(outcome, EXIT_FAILED)


if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "egl")
    sys.exit(main())
