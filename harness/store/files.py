"""Every write the store makes to a run folder, in one place.

Three kinds of write exist: an atomic replace (write a temporary file beside the target,
sync it, rename it over the target), an append of whole lines, and a rename. Each one passes
through `io_point`, which is also where the reliability tests inject a crash: with
`HARNESS_FAULT_AT=N` in the environment the process ends with `os._exit(FAULT_EXIT)` just
before its Nth write, and with `HARNESS_FAULT_COUNT=FILE` it writes how many writes it made
into FILE when it exits. Neither variable is set in normal use.

A failed write (a full disk, a folder that became read-only) removes its temporary file and
raises `StoreWriteError`, which names the file and the reason in one line.
"""

from __future__ import annotations

import atexit
import csv
import io
import json
import os
from pathlib import Path

FAULT_EXIT = 97
"""The exit code of a process stopped by `HARNESS_FAULT_AT`."""

_writes = 0
_fault_at = int(os.environ.get("HARNESS_FAULT_AT", "0") or 0)


class StoreWriteError(OSError):
    """A write into the results store failed; the message names the file and the reason."""


def io_point(kind: str, path: Path) -> None:
    """Counts one write; ends the process before it when it is the `HARNESS_FAULT_AT`th."""
    global _writes
    _writes += 1
    if _fault_at and _writes == _fault_at:
        os._exit(FAULT_EXIT)


def _write_count() -> None:
    target = os.environ.get("HARNESS_FAULT_COUNT")
    if target:
        Path(target).write_text(f"{_writes}\n")


atexit.register(_write_count)


def _failed(path: Path, err: OSError) -> StoreWriteError:
    return StoreWriteError(err.errno, f"cannot write {path}: {err.strerror or err}")


def atomic_write(path: Path, data: str | bytes) -> None:
    """Replaces `path` with `data` at once: a reader sees the old file or the new one."""
    path = Path(path)
    io_point("write", path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb" if isinstance(data, bytes) else "w") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise _failed(path, err) from None


def atomic_save(path: Path, save) -> None:
    """Like `atomic_write`, for a writer that takes a file object (`torch.save`)."""
    path = Path(path)
    io_point("write", path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            save(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise _failed(path, err) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def append_lines(path: Path, text: str) -> None:
    """Appends whole lines (`text` ends with a newline) to `path`."""
    path = Path(path)
    io_point("append", path)
    try:
        with open(path, "a") as f:
            f.write(text)
            f.flush()
    except OSError as err:
        raise _failed(path, err) from None


def rename(src: Path, dst: Path) -> None:
    """Moves `src` to `dst` (same file system)."""
    io_point("rename", Path(dst))
    try:
        os.replace(src, dst)
    except OSError as err:
        raise _failed(Path(dst), err) from None


def write_json(path: Path, obj: dict) -> None:
    atomic_write(path, json.dumps(obj, indent=2) + "\n")


def read_json(path: Path) -> dict | None:
    """The object in `path`, or None when it is missing, unreadable or not an object."""
    try:
        value = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return value if isinstance(value, dict) else None


def csv_text(columns: tuple[str, ...] | list[str], rows: list[dict], header: bool = True) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(
        buf, fieldnames=list(columns), extrasaction="ignore", lineterminator="\n"
    )
    if header:
        writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()
