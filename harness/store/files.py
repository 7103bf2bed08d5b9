"""Every write the store makes to a run folder, in one place.

Three kinds of write exist: an atomic replace (write a temporary file beside the target,
sync it, rename it over the target), an append of whole lines, and a rename. Each one passes
through `io_point`, which counts them (`_writes`) and is where the reliability tests
(tests/test_faults.py) inject a crash: with `_fault_at = N` the process ends with
`os._exit(FAULT_EXIT)` just before its Nth write, and with `_fault_torn = F` as well
(0 < F < 1) in the middle of it: the file being written keeps that fraction of the write's
bytes, at least one and not all, as after a kill or a power cut. Both are 0 in normal use.

A failed write (a full disk, a folder that became read-only) removes its temporary file and
raises `StoreWriteError`, which names the file and the reason in one line.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

from harness.errors import WriteError

FAULT_EXIT = 97
"""The exit code of a process stopped by `_fault_at`."""

_writes = 0
_fault_at = 0
_fault_torn = 0.0
_tearing = False


class StoreWriteError(WriteError):
    """A write into the results store failed; the message names the file and the reason."""


def io_point(kind: str, path: Path) -> None:
    """Counts one write; ends the process before it when it is the `_fault_at`th (or,
    torn, has `_tear` end it part way through; a rename has no middle)."""
    global _writes, _tearing
    _writes += 1
    if _fault_at and _writes == _fault_at:
        if not _fault_torn or kind == "rename":
            os._exit(FAULT_EXIT)
        _tearing = True


def _tear(f, start: int = 0) -> None:
    """Called by a writer once its bytes are in the open file `f`, before it commits them: in
    the write `io_point` marked torn, keeps the `_fault_torn` fraction of the bytes
    written after offset `start` and ends the process."""
    if _tearing:
        f.flush()
        written = os.fstat(f.fileno()).st_size - start
        kept = min(max(int(written * _fault_torn), 1), written - 1)
        os.ftruncate(f.fileno(), start + kept)
        os._exit(FAULT_EXIT)


def _failed(path: Path, err: OSError, what: str = "write") -> StoreWriteError:
    return StoreWriteError(err.errno, f"cannot {what} {path}: {err.strerror or err}")


def make_folder(path: Path, exist_ok: bool = True) -> None:
    """Creates the folder `path` and its parents (not a counted write)."""
    try:
        Path(path).mkdir(parents=True, exist_ok=exist_ok)
    except OSError as err:
        raise _failed(Path(path), err, "create the folder") from None


def open_lock_file(path: Path) -> int:
    """A descriptor of the lock file `path`, created if missing (not a counted write)."""
    try:
        return os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as err:
        raise _failed(Path(path), err) from None


def _temporary(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def remove_stale_temporaries(folder: Path) -> None:
    """Removes the temporary files (`_temporary`) in `folder` that killed processes left in the
    middle of an atomic write (a checkpoint's is as large as the replay); a file whose process
    is alive on this host is kept. Best effort: a folder that takes no writes keeps them."""
    for tmp in Path(folder).glob(".*.tmp"):
        pid = tmp.name.split(".")[-2]
        if not pid.isdigit() or pid_alive(int(pid)):
            continue
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass


def pid_alive(pid: int) -> bool:
    """Whether process `pid` exists on this host (one of another user's counts as alive)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _discard(tmp: Path) -> None:
    """Removes a failed write's temporary file; on a read-only folder there is none, and
    unlinking raises."""
    try:
        tmp.unlink(missing_ok=True)
    except OSError:
        pass


def atomic_write(path: Path, data: str | bytes) -> None:
    """Replaces `path` with `data` at once: a reader sees the old file or the new one."""
    raw = data if isinstance(data, bytes) else data.encode()
    atomic_save(path, lambda f: f.write(raw))


def atomic_save(path: Path, save) -> None:
    """Like `atomic_write`, for a writer that takes a file object (`torch.save`)."""
    path = Path(path)
    io_point("write", path)
    tmp = _temporary(path)
    sink = None
    try:
        with open(tmp, "wb") as f:
            sink = _Sink(f)
            save(sink)
            _tear(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as err:
        _discard(tmp)
        raise _failed(path, err) from None
    except BaseException:
        _discard(tmp)
        if sink is not None and sink.error is not None:
            raise _failed(path, sink.error) from None
        raise


class _Sink:
    """A file's `write` that keeps the OSError of a failed one: `torch.save` turns a full disk
    into a RuntimeError ("unexpected pos ...") that does not say so."""

    def __init__(self, f) -> None:
        self.f, self.error = f, None

    def write(self, data) -> int:
        try:
            return self.f.write(data)
        except OSError as err:
            self.error = err
            raise

    def flush(self) -> None:
        self.f.flush()


def append_lines(path: Path, text: str) -> None:
    """Appends whole lines (`text` ends with a newline) to `path`."""
    path = Path(path)
    io_point("append", path)
    try:
        with open(path, "a") as f:
            start = os.fstat(f.fileno()).st_size
            f.write(text)
            _tear(f, start)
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
