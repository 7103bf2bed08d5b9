"""The results store: one folder per run, every file written atomically.

DIR/<algo>/<suite>/<task>/seed_<k>/
    config.json      the full resolved config, package versions, git commit, device
    eval.csv         one row per evaluation episode: frame, episode, return, length
    train.csv        one row per training episode: losses averaged over it, frames/s
    status.json      running | done | failed, with the error and where it happened
    checkpoint.pt    agent, optimizers, replay, every RNG and the loop's counters
    run.lock         held while a process trains this run
"""

from __future__ import annotations

import csv
import datetime as dt
import fcntl
import io
import json
import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path

from harness.errors import UserError

EVAL_COLUMNS = ("frame", "episode", "return", "length")
TRAIN_COLUMNS = ("frame", "step", "episode", "episode_return", "fps")
IDENTITY_KEYS = ("algo", "task", "seed", "preset", "train", "agent")
_PACKAGES = ("torch", "numpy", "mujoco", "dm_control", "gymnasium", "smuco-bench")


def run_dir(root: Path, algo: str, task: str, seed: int, variant: str = "") -> Path:
    suite, name = task.split("/", 1)
    algo_folder = f"{algo}@{variant}" if variant else algo
    return Path(root) / algo_folder / suite / name / f"seed_{seed}"


def atomic_write(path: Path, data: str | bytes) -> None:
    """Writes to a temporary file beside `path`, syncs it, then renames it over `path`."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    mode = "wb" if isinstance(data, bytes) else "w"
    with open(tmp, mode) as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_json(path: Path, obj: dict) -> None:
    atomic_write(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


def read_json(path: Path) -> dict | None:
    try:
        return json.loads(Path(path).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def csv_text(columns: tuple[str, ...] | list[str], rows: list[dict]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(
        buf, fieldnames=list(columns), extrasaction="ignore", lineterminator="\n"
    )
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def provenance(device: str) -> dict:
    versions = {}
    for pkg in _PACKAGES:
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    versions["python"] = sys.version.split()[0]
    return {
        "versions": versions,
        "git_commit": _git_commit(),
        "device": device,
        "host": platform.node(),
        "created": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
    }


def _git_commit() -> str | None:
    repo = Path(__file__).resolve().parent.parent
    try:
        out = subprocess.run(
            ["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    if out.returncode != 0:
        return None
    dirty = subprocess.run(
        ["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
        capture_output=True,
        text=True,
        timeout=5,
    ).stdout.strip()
    return out.stdout.strip() + ("+dirty" if dirty else "")


def config_differences(saved: dict, new: dict) -> list[str]:
    """Keys (dotted) whose values differ between two resolved configs' identity parts."""
    diffs: list[str] = []

    def walk(a, b, prefix: str) -> None:
        if isinstance(a, dict) and isinstance(b, dict):
            for key in sorted(set(a) | set(b)):
                walk(a.get(key), b.get(key), f"{prefix}.{key}" if prefix else key)
        elif a != b:
            diffs.append(f"{prefix}: {a!r} -> {b!r}")

    for key in IDENTITY_KEYS:
        walk(saved.get(key), new.get(key), key)
    return diffs


def _budgets(saved: dict, new: dict, diffs: list[str]) -> tuple[int, int] | None:
    """(stored, new) frame budgets when `diffs` (config_differences) is `train.frames` alone."""
    if len(diffs) == 1 and diffs[0].startswith("train.frames:"):
        return saved["train"]["frames"], new["train"]["frames"]
    return None


def check_compatible(path: Path, config: dict, extend: bool = False) -> None:
    """Raises UserError if `path` holds a run whose config differs from `config`.

    With `extend`, a stored run whose only difference is a smaller `train.frames` is
    compatible: `extend_budget` raises its budget before it resumes."""
    saved = read_json(Path(path) / "config.json")
    if saved is None:
        return
    diffs = config_differences(saved, config)
    if not diffs:
        return
    budgets = _budgets(saved, config, diffs)
    if budgets is None or (not extend and budgets[0] > budgets[1]):
        raise UserError(
            f"{path} holds a run with a different config ({'; '.join(diffs[:3])}); "
            "use another --out or the same settings"
        )
    old, new = budgets
    if not extend:
        raise UserError(
            f"{path} holds a run with a budget of {old} frames, not {new}; "
            f"add --extend to continue it to {new} frames, or use another --out"
        )
    if new < old:
        raise UserError(
            f"--extend: {path} holds a run with a budget of {old} frames; "
            f"{new} frames would shorten it (a budget can only grow)"
        )
    every = saved["train"]["eval_every_frames"]
    if old % every:
        # Its last evaluation was off schedule, and an evaluation draws from the RNGs:
        # continuing it would not give the run a larger budget would have given.
        raise UserError(
            f"--extend: {path} holds a run with a budget of {old} frames, not a multiple of "
            f"eval_every_frames={every}; only a run that ended on its evaluation schedule "
            "can be extended"
        )


def extend_budget(path: Path, config: dict) -> int | None:
    """Raises the stored run's `train.frames` to `config`'s; returns the old budget, or None
    when there was nothing to extend. The caller holds the run's lock.

    Nothing else depends on the budget (no schedule, the replay's capacity is its own key), so
    the extended run continues from its last checkpoint exactly as a run started with the
    larger budget would: its evaluation rows up to the old budget are kept as they are. Each
    extension is recorded in config.json under `extensions`, with the code that made it."""
    path = Path(path)
    saved = read_json(path / "config.json")
    budgets = _budgets(saved, config, config_differences(saved, config)) if saved else None
    if budgets is None or budgets[0] >= budgets[1]:
        return None
    old, new = budgets
    made = provenance(saved.get("device", ""))
    record = {"from_frames": old, "to_frames": new, "extended": made["created"]}
    record |= {key: made[key] for key in ("git_commit", "versions", "host")}
    saved["train"]["frames"] = new
    saved.setdefault("extensions", []).append(record)
    write_json(path / "config.json", saved)
    status = read_json(path / "status.json")
    if status is not None:
        if status.get("state") == "done":
            status["state"] = "running"  # resumable: `harness status` shows it as stopped
        status["frames_total"] = new
        write_json(path / "status.json", status)
    return old


class RunBusy(UserError):
    """Another process holds the run's lock."""


class RunLock:
    """An exclusive, non-blocking lock on a run folder, released when the process ends."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path) / "run.lock"
        self._fd: int | None = None

    def __enter__(self) -> RunLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise RunBusy(f"{self.path.parent} is being trained by another process") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None
