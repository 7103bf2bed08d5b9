"""A run's identity: what config.json records beside the config, and when a stored run is
the run a command asks for (or that run with a smaller budget, which `--extend` raises).

A stored run is the run asked for when the fields that decide its results are equal, compared
one by one, so that adding a field to a config dataclass leaves every stored run valid:

- A field the stored config lacks compares as the dataclass's default. The rule for a new
  field: its default reproduces what the code did before the field existed.
- A field marked `field(..., metadata={"result": False})` does not change results (a staging
  or logging option) and is not compared.
- A stored field the code no longer has is a difference, unless `RETIRED_FIELDS` lists the
  stored value as what the code now does without it.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

from harness.errors import UserError
from harness.store.files import read_json, write_json

FORMAT_VERSION = 1
"""config.json's layout (its `format` key). A config.json without the key is format 0: written
before the key existed, it reads as format 1. One of a newer format than this is refused."""

IDENTITY_KEYS = ("algo", "task", "seed", "preset", "train", "agent")
SECTIONS = ("train", "agent")
"""The identity keys that hold a config dataclass, compared field by field."""

RETIRED_FIELDS: dict[str, tuple] = {
    # Settled readings of SMuCo (issue 20): SAC reads the z of the views the agent acts on,
    # and the agent acts on the centre windows (or its fixed ones, a setting of its own).
    "smuco.sac_views": ("act",),
    "smuco.act_views": ("center",),
}
"""Fields the code no longer has ("train.<field>", or "<algo>.<field>" for an agent's), each
with the stored values that mean what the code now does without it: a stored run holding one
of those values is still the run asked for. Add a field here when removing it from a config
dataclass."""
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


def config_differences(
    saved: dict, new: dict, sections: dict[str, type] | None = None
) -> list[str]:
    """What differs, as "key: old -> new" (dotted keys), between a stored config and a
    resolved one in the parts that decide a run's results (IDENTITY_KEYS).

    `sections` names the config dataclass of each of SECTIONS ({"train": TrainConfig, "agent":
    the algorithm's config}), whose defaults and field metadata decide how a field missing on
    either side compares (the module's docstring); without it every key is compared as it is."""
    diffs = [
        f"{key}: {saved.get(key)!r} -> {new.get(key)!r}"
        for key in IDENTITY_KEYS
        if key not in SECTIONS and saved.get(key) != new.get(key)
    ]
    for section in SECTIONS:
        old, cur = saved.get(section), new.get(section)
        if not isinstance(old, dict) or not isinstance(cur, dict):
            if old != cur:
                diffs.append(f"{section}: {old!r} -> {cur!r}")
            continue
        cls = (sections or {}).get(section)
        known = {f.name: f for f in dataclasses.fields(cls)} if cls else {}
        owner = "train" if section == "train" else saved.get("algo")
        for name in sorted(set(old) | set(cur)):
            spec = known.get(name)
            if spec is not None and not spec.metadata.get("result", True):
                continue  # it does not change results
            if cls and spec is None and name not in cur:
                equivalent = RETIRED_FIELDS.get(f"{owner}.{name}", ())
                if _plain(old[name]) in [_plain(v) for v in equivalent]:
                    continue  # the value that means what the code now does without it
            if name in old:
                before, before_text = old[name], repr(old[name])
            elif spec is not None and _default(spec) is not _ABSENT:
                before = _default(spec)
                before_text = f"{before!r} (not stored: the default)"
            else:
                before, before_text = _ABSENT, "(not stored)"
            after = cur.get(name, _ABSENT)
            after_text = repr(after) if name in cur else "(no such field now)"
            if _plain(before) != _plain(after):
                diffs.append(f"{section}.{name}: {before_text} -> {after_text}")
    return diffs


_ABSENT: Any = object()


def _default(spec: dataclasses.Field) -> Any:
    if spec.default is not dataclasses.MISSING:
        return spec.default
    if spec.default_factory is not dataclasses.MISSING:
        return spec.default_factory()
    return _ABSENT


def _plain(value: Any) -> Any:
    """`value` as config.json holds it (tuples as lists)."""
    return value if value is _ABSENT else json.loads(json.dumps(value))


def _format(saved: dict) -> int:
    fmt = saved.get("format", 0)
    return fmt if isinstance(fmt, int) and not isinstance(fmt, bool) else -1


def _budgets(saved: dict, new: dict, diffs: list[str]) -> tuple[int, int] | None:
    """(stored, new) frame budgets when `diffs` (config_differences) is `train.frames` alone."""
    if len(diffs) == 1 and diffs[0].startswith("train.frames:"):
        return saved["train"]["frames"], new["train"]["frames"]
    return None


def check_compatible(
    path: Path, config: dict, extend: bool = False, sections: dict[str, type] | None = None
) -> None:
    """Raises UserError if `path` holds a run whose config differs from `config` (compared by
    `config_differences` with `sections`), or one of a config.json format newer than this
    code's.

    With `extend`, a stored run whose only difference is a smaller `train.frames` is
    compatible: `extend_budget` raises its budget before it resumes."""
    saved = read_json(Path(path) / "config.json")
    if saved is None:
        return
    fmt = _format(saved)
    if not 0 <= fmt <= FORMAT_VERSION:
        raise UserError(
            f"{path}/config.json has format {saved.get('format')!r}, which this code does not "
            f"know (it reads formats 0 to {FORMAT_VERSION}): a newer smuco-bench wrote it; "
            "update this checkout, or use another --out"
        )
    diffs = config_differences(saved, config, sections)
    if not diffs:
        return
    budgets = _budgets(saved, config, diffs)
    if budgets is None or (not extend and budgets[0] > budgets[1]):
        more = f"; {len(diffs) - 3} more" if len(diffs) > 3 else ""
        raise UserError(
            f"{path} holds a run with a different config ({'; '.join(diffs[:3])}{more}); "
            "use another --out, or that run's settings (--extend raises its budget when "
            "--frames is all that differs)"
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


def extend_budget(path: Path, config: dict, sections: dict[str, type] | None = None) -> int | None:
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
    diffs = config_differences(saved, config, sections) if saved else []
    budgets = _budgets(saved, config, diffs) if saved else None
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
