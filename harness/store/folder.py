"""`RunFolder`: the one type that knows a run folder's files, keys and states.

    DIR/<algo>[@<variant>]/<suite>/<task>/seed_<k>/
        config.json     the full resolved config, format version, package versions, commit
        eval.csv        one row per evaluation episode: frame, episode, return, length,
                        success_once, success_at_end (1 or 0; empty for an environment that
                        reports no success, as DMC's; files of older code lack both columns)
        train.csv       one row per training episode: losses averaged over it, frames/s
        status.json     what the run's last process said: running | done | failed, the frames
                        of its last checkpoint, and (rewritten at each training episode's end)
                        the frames trained so far and that episode's frames/s
        job.json        the executor, the log, one record per attempt (start, end, outcome)
        checkpoint.pt   agent, optimizers, replay, every RNG and the loop's counters
        error.log       the traceback of a failed run
        run.log         stdout and stderr of the run's processes (local executor)
        run.lock        held while a process trains this run
        .restart-<time>/ the files of an earlier run moved aside by `--restart`

A run's state is derived here and nowhere else (`RunFolder.record`), from status.json, job.json,
config.json and what the executors know of its jobs:

    done      trained to its budget (config.json's `train.frames`)
    running   a process trains it now
    stopped   said running (or done, before `--extend`), but no process trains it: rerun to resume
    queued    submitted to Slurm, not started
    pending   expanded by `harness run`, not started
    lost      its Slurm job is gone from the queue and the run neither finished nor failed
    failed    an error stopped it (status.json's `error`, error.log)
    broken    it has run files but no readable config.json: it can be neither resumed nor counted

Folders under hidden folders (`.old/`, `.submitit/`, `.harness/`) are never runs.
"""

from __future__ import annotations

import csv
import datetime as dt
import fcntl
import os
import re
import socket
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from harness.errors import UserError
from harness.store import files

EVAL_COLUMNS = ("frame", "episode", "return", "length", "success_once", "success_at_end")
"""eval.csv's columns; readers take them by name, as older files lack the last two."""
TRAIN_COLUMNS = ("frame", "step", "episode", "episode_return", "fps")
STATES = ("done", "running", "stopped", "queued", "pending", "lost", "failed", "broken")
ENDED = ("done", "failed", "lost", "broken")
"""States in which nothing more will happen to a run without a new `harness run`."""
RUN_FILES = ("config.json", "status.json", "job.json", "eval.csv", "checkpoint.pt", "run.log")
MANIFEST = Path(".harness") / "runs.json"
"""Every run ever expanded into a results folder (pending runs, Slurm job ids and logs)."""


def now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


def run_dir(root: Path, algo: str, task: str, seed: int, variant: str = "") -> Path:
    suite, name = task.split("/", 1)
    algo_folder = f"{algo}@{variant}" if variant else algo
    return Path(root) / algo_folder / suite / name / f"seed_{seed}"


class RunBusy(UserError):
    """Another process holds the run's lock."""


class RunLock:
    """An exclusive, non-blocking lock on a run folder, released when the process ends."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path) / "run.lock"
        self._fd: int | None = None

    def __enter__(self) -> RunLock:
        files.make_folder(self.path.parent)
        fd = files.open_lock_file(self.path)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise RunBusy(f"{self.path.parent} is being trained by another process") from None
        try:
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
        except OSError:
            pass  # the pid is for people; on a full disk the lock still holds
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


@dataclass(frozen=True)
class RunRecord:
    """What a run folder says about its run, read once; `state` is one of STATES."""

    path: Path
    algo: str
    variant: str
    task: str
    seed: int | None
    state: str
    frames_done: int | None
    """The frames of the run's last checkpoint: where a resume starts."""
    frames_total: int | None
    last_return: float | None
    log: str | None
    error: str | None
    config: dict | None
    """config.json (None when missing or unreadable)."""
    status: dict
    job_id: str | None
    frames_trained: int | None = None
    """The frames trained so far (at the last episode's end): frames_done or more."""
    fps: float | None = None
    """The last training episode's frames per second (None before one ended in this process)."""

    @property
    def label(self) -> str:
        algo = f"{self.algo}@{self.variant}" if self.variant else self.algo
        return f"{algo} {self.task} seed {self.seed if self.seed is not None else '?'}"


class RunFolder:
    """One run's folder: its paths, what it says, and every write a run makes to it."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"RunFolder({str(self.path)!r})"

    # -- paths
    config_file = property(lambda self: self.path / "config.json")
    eval_file = property(lambda self: self.path / "eval.csv")
    train_file = property(lambda self: self.path / "train.csv")
    status_file = property(lambda self: self.path / "status.json")
    job_file = property(lambda self: self.path / "job.json")
    checkpoint_file = property(lambda self: self.path / "checkpoint.pt")
    error_file = property(lambda self: self.path / "error.log")
    run_log = property(lambda self: self.path / "run.log")
    tensorboard_dir = property(lambda self: self.path / "tensorboard")

    # -- reading
    def config(self) -> dict | None:
        return files.read_json(self.config_file)

    def status(self) -> dict:
        return files.read_json(self.status_file) or {}

    def job(self) -> dict:
        return files.read_json(self.job_file) or {}

    def has_checkpoint(self) -> bool:
        return self.checkpoint_file.is_file()

    def budget(self) -> int | None:
        frames = ((self.config() or {}).get("train") or {}).get("frames")
        return frames if isinstance(frames, int) else None

    def curve_rows(self) -> int:
        """Data rows in eval.csv and train.csv: the curves a run must never lose."""
        rows = 0
        for path in (self.eval_file, self.train_file):
            try:
                with open(path) as f:
                    rows += max(0, sum(1 for line in f if line.strip()) - 1)
            except OSError:
                pass
        return rows

    def last_evaluation(self) -> tuple[int, float] | None:
        """eval.csv's last evaluation: its frame and mean return, or None when it has none."""
        try:
            with open(self.eval_file) as f:
                rows = list(csv.DictReader(f))
            if not rows:
                return None
            frame = int(rows[-1]["frame"])
            returns = [float(r["return"]) for r in rows if int(r["frame"]) == frame]
            return frame, sum(returns) / len(returns)
        except (OSError, KeyError, ValueError):
            return None

    def is_done(self) -> bool:
        """Trained to its budget: status says done and no `--extend` has raised the budget."""
        status = self.status()
        if status.get("state") != "done":
            return False
        budget, frames = self.budget(), status.get("frames_done")
        return budget is None or not isinstance(frames, int) or frames >= budget

    def log(self, entry: dict | None = None) -> str | None:
        """Where to read what happened: the run's own log, else its job's, else error.log."""
        for source in (self.status(), self.job(), entry or {}):
            if source.get("log"):
                return str(source["log"])
        return str(self.error_file) if self.error_file.is_file() else None

    def record(
        self, entry: dict | None = None, known_jobs: Iterable[str] | None = None
    ) -> RunRecord:
        """The run as the folder (and the manifest `entry`) tell it. `known_jobs`: the ids of
        jobs Slurm still knows, when asked; a Slurm run whose job is not among them is lost."""
        entry = entry or {}
        config = self.config()
        status, job = self.status(), self.job()
        attempts = job.get("attempts") or []
        job_id = (attempts[-1].get("job_id") if attempts else None) or entry.get("job_id")
        state = status.get("state")
        copied: tuple[int, float] | None = None  # (frame, return) of a copy's last evaluation
        if state == "done" and not self.is_done():
            state = "stopped"
        elif state == "running" and attempts and _gone(attempts[-1]):
            state = "stopped"
        elif state is None:
            running = attempts and "end" not in attempts[-1] and not _gone(attempts[-1])
            if running:
                state = "running"
            elif not attempts and not self.has_checkpoint() and (copied := self.last_evaluation()):
                # Only the curves and config (results/reference/): done if they reach the budget.
                budget = self.budget()
                state = "done" if budget is not None and copied[0] >= budget else "stopped"
            elif self.has_checkpoint() or self.curve_rows():
                state = "stopped"
            else:
                state = "queued" if job_id else "pending"
        if config is None and state != "failed" and self._has_run_files():
            state = "broken"
        if (
            known_jobs is not None
            and job_id
            and (job.get("executor") or entry.get("executor")) == "slurm"
            and state in ("running", "queued", "stopped")
            and job_id not in set(known_jobs)
        ):
            state = "lost"
        algo, variant, task, seed = _identity(self.path, config, entry)
        copied = copied if state in ("done", "stopped") else None  # a copy: its last evaluation
        frames_total = (
            ((config or {}).get("train") or {}).get("frames")
            or status.get("frames_total")
            or entry.get("frames_total")
        )
        error = status.get("error") if state == "failed" else None
        if state == "broken":
            error = "no readable config.json"
        elif state == "lost":
            error = f"Slurm no longer knows job {job_id}; rerun `harness run` to resume"
        return RunRecord(
            path=self.path,
            algo=algo,
            variant=variant,
            task=task,
            seed=seed,
            state=state,
            frames_done=status.get("frames_done", copied[0] if copied else None),
            frames_total=frames_total,
            last_return=status.get("last_eval_return", copied[1] if copied else None),
            log=self.log(entry),
            error=error,
            config=config,
            status=status,
            job_id=job_id,
            frames_trained=status.get("frames_trained", status.get("frames_done")),
            fps=status.get("fps"),
        )

    def _has_run_files(self) -> bool:
        """Files only a started run writes (a pending run has at most job.json and run.log)."""
        return any(
            (self.path / name).exists()
            for name in ("config.json", "status.json", "eval.csv", "train.csv", "checkpoint.pt")
        )

    # -- writing
    def lock(self) -> RunLock:
        return RunLock(self.path)

    def remove_stale_temporaries(self) -> None:
        """What a killed process's atomic writes left behind; the caller holds the lock."""
        files.remove_stale_temporaries(self.path)

    def write_config(self, config: dict) -> None:
        files.write_json(self.config_file, config)

    def write_status(self, status: dict) -> None:
        files.write_json(self.status_file, status | {"updated": now()})

    def write_eval(self, rows: list[dict]) -> None:
        files.atomic_write(self.eval_file, files.csv_text(EVAL_COLUMNS, rows))

    def append_train(self, columns: list[str], row: dict) -> None:
        new = not self.train_file.exists() or self.train_file.stat().st_size == 0
        files.append_lines(self.train_file, files.csv_text(columns, [row], header=new))

    def keep_train_rows(self, rows: int) -> None:
        """Cuts train.csv back to its header and first `rows` rows (a resume replays the rest,
        and a kill in the middle of an append leaves part of a line); with no rows, to nothing,
        as the header may be the part, and the next row writes it again."""
        if not self.train_file.exists():
            return
        text = self.train_file.read_text()
        kept = "".join(text.splitlines(keepends=True)[: 1 + rows]) if rows else ""
        if kept != text:
            files.atomic_write(self.train_file, kept)

    def save_checkpoint(self, state: dict) -> None:
        import torch

        files.atomic_save(self.checkpoint_file, lambda f: torch.save(state, f))

    def load_checkpoint(self, map_location=None) -> dict:
        """The checkpoint, loaded without running code from it (`weights_only`)."""
        import pickle

        import torch

        try:
            return torch.load(self.checkpoint_file, map_location=map_location, weights_only=True)
        except pickle.UnpicklingError as err:
            blocked = re.search(r"GLOBAL (\S+)", str(err))
            what = f" ({blocked.group(1)})" if blocked else ""
            raise UserError(
                f"{self.checkpoint_file}: holds an object other than tensors and plain "
                f"values{what}; it is not loaded, since unpickling it could run code"
            ) from None

    def begin_attempt(
        self, executor: str, log: str | None, job_id: str | None = None, restart: int = 0
    ) -> dict:
        """Records the start of a process's attempt at this run in job.json; returns it."""
        status = self.status()
        attempt = {
            "start": now(),
            "t_start": time.time(),
            "host": socket.gethostname(),
            "pid": os.getpid(),
            "job_id": job_id,
            "restart": restart,
            "resumed_from_frame": status.get("frames_done") if self.has_checkpoint() else None,
        }
        job = self.job() or {"attempts": []}
        job |= {"executor": executor, "log": log, "job_id": job_id}
        job.setdefault("attempts", []).append(attempt)
        files.write_json(self.job_file, job)
        return attempt

    def end_attempt(self, outcome: str, error: str | None = None) -> None:
        job = self.job()
        attempts = job.get("attempts") or []
        if not attempts:
            return
        mine = next((a for a in reversed(attempts) if a.get("pid") == os.getpid()), None)
        if mine is None:
            return
        mine |= {"end": now(), "t_end": time.time(), "outcome": outcome}
        if error:
            mine["error"] = error
        files.write_json(self.job_file, job)

    def mark_failed(
        self, error: str, log: str | Path | None = None, trace: str | None = None
    ) -> bool:
        """The one writer of "failed": records `error` (and `trace` into error.log) unless the
        run is done or another process trains it now. Returns whether it wrote."""
        try:
            with self.lock():
                status = self.status()
                if status.get("state") == "done":
                    return False
                if trace:
                    files.atomic_write(self.error_file, trace)
                if status.get("state") != "failed" or not status.get("error"):
                    status |= {"state": "failed", "error": error}
                if log:
                    status["log"] = str(log)
                self.write_status(status)
                return True
        except RunBusy:
            return False
        except OSError:
            # A failure handler must not fail: a full disk or a read-only folder leaves the
            # run as it was, and the executor still reports the error.
            return False

    def needs_restart(self, budget: int | None = None) -> bool:
        """Whether training this run (to `budget`, else its own) would have to start over
        curves whose checkpoint is gone."""
        if self.has_checkpoint() or not self.curve_rows():
            return False
        done_to = self.budget() if self.is_done() else None
        return done_to is None or (budget is not None and budget > done_to)

    def check_resumable(self, budget: int | None = None) -> None:
        """Refuses, in one line naming the choices, to train over curves without a checkpoint:
        curves are the most valuable thing a run leaves, and they are never deleted."""
        if not self.needs_restart(budget):
            return
        rows = self.curve_rows()
        raise UserError(
            f"{self.path} has {rows} rows in eval.csv/train.csv but no checkpoint.pt to "
            "resume from; choose --restart (moves them aside to a .restart-<time> folder and "
            "trains from frame 0) or another --out"
        )

    def move_aside(self) -> Path:
        """Moves every file of the run but its lock and log into `.restart-<UTC time>/`."""
        stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
        aside = self.path / f".restart-{stamp}"
        files.make_folder(aside, exist_ok=False)
        for item in sorted(self.path.iterdir()):
            if item.name in ("run.lock", "run.log") or item.name.startswith("."):
                continue
            files.rename(item, aside / item.name)
        return aside


def _gone(attempt: dict) -> bool:
    """The attempt ended without finishing, or its process on this host no longer exists."""
    if "end" in attempt:
        return attempt.get("outcome") != "done"
    if attempt.get("host") != socket.gethostname() or not attempt.get("pid"):
        return False
    return not files.pid_alive(int(attempt["pid"]))


def _identity(folder: Path, config: dict | None, entry: dict) -> tuple[str, str, str, int | None]:
    """(algo, variant, task, seed) from config.json, else the manifest, else the path."""
    source = config if (config or {}).get("algo") else entry
    if source.get("algo"):
        return source["algo"], source.get("variant") or "", source["task"], source.get("seed")
    algo, _, variant = folder.parent.parent.parent.name.partition("@")
    task = f"{folder.parent.parent.name}/{folder.parent.name}"
    try:
        seed = int(folder.name.removeprefix("seed_"))
    except ValueError:
        seed = None
    return algo, variant, task, seed


# -- a results folder: its runs and its manifest


def read_manifest(root: Path) -> dict[str, dict]:
    return files.read_json(Path(root) / MANIFEST) or {}


def update_manifest(root: Path, entries: dict[Path, dict]) -> None:
    """Merges `entries` ({run folder: fields}) into the manifest, under a lock."""
    root = Path(root)
    path = root / MANIFEST
    files.make_folder(path.parent)
    with os.fdopen(files.open_lock_file(path.parent / "runs.lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        files.remove_stale_temporaries(path.parent)
        manifest = read_manifest(root)
        for folder, fields in entries.items():
            key = str(Path(folder).resolve().relative_to(root.resolve()))
            manifest[key] = manifest.get(key, {}) | fields
        files.write_json(path, manifest)


def manifest_entry(root: Path, folder: Path, manifest: dict | None = None) -> dict:
    manifest = read_manifest(root) if manifest is None else manifest
    try:
        key = str(Path(folder).resolve().relative_to(Path(root).resolve()))
    except ValueError:
        return {}
    return manifest.get(key, {})


def find_runs(root: Path) -> list[RunFolder]:
    """Every run folder under `root`: `seed_*` folders holding a run file, and the manifest's
    runs, outside hidden folders, in path order."""
    root = Path(root)
    found = {
        p.parent
        for name in RUN_FILES
        for p in root.glob(f"**/seed_*/{name}")
        if not any(part.startswith(".") for part in p.parent.relative_to(root).parts)
    }
    found |= {root / key for key in read_manifest(root)}
    return [RunFolder(p) for p in sorted(found)]


def records(root: Path, known_jobs: Iterable[str] | None = None) -> list[RunRecord]:
    """`find_runs(root)` read as records, each with its manifest entry."""
    manifest = read_manifest(root)
    jobs = set(known_jobs) if known_jobs is not None else None
    return [f.record(manifest_entry(root, f.path, manifest), jobs) for f in find_runs(root)]
