"""A run's identity: what config.json records beside the config, and when a stored run is
the run a command asks for (or that run with a smaller budget, which `--extend` raises)."""

from __future__ import annotations

import datetime as dt
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path

from harness.errors import UserError
from harness.store.files import read_json, write_json

IDENTITY_KEYS = ("algo", "task", "seed", "preset", "train", "agent")
_PACKAGES = ("torch", "numpy", "mujoco", "dm_control", "gymnasium", "smuco-bench")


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
    repo = Path(__file__).resolve().parents[2]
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
    extension is recorded in config.json under `extensions`, with the code that made it.
    config.json is the only file written: a run is done only once its status reaches the
    budget config.json holds (`RunFolder.is_done`), so there is no second write to lose."""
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
    return old
