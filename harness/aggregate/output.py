"""Atomic writes: every output goes to a temporary file first and is then renamed into place,
so an interrupted or failed command never leaves a half-written table or figure behind.
"""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path

from matplotlib.figure import Figure

from harness.errors import WriteError

FIGURE_FORMATS = ("png", "pdf")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes(path: Path, data: bytes) -> Path:
    """Write `data` to `path` through a temporary file in the same folder and os.replace; a
    failed write (an unwritable folder, a full disk) raises WriteError naming `path`."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handle, temp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as err:
        raise WriteError(err.errno, f"cannot write {path}: {err.strerror or err}") from None
    try:
        with os.fdopen(handle, "wb") as file:
            file.write(data)
        os.chmod(temp, 0o666 & ~_umask())
        os.replace(temp, path)
    except OSError as err:
        Path(temp).unlink(missing_ok=True)
        raise WriteError(err.errno, f"cannot write {path}: {err.strerror or err}") from None
    except BaseException:
        Path(temp).unlink(missing_ok=True)
        raise
    return path


def write_text(path: Path, text: str) -> Path:
    """Write UTF-8 `text` to `path` atomically."""
    return write_bytes(path, text.encode("utf-8"))


def figure_bytes(fig: Figure, fmt: str) -> bytes:
    """Render `fig` in memory as `fmt` ("png" or "pdf")."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format=fmt, dpi=120, bbox_inches="tight")
    return buffer.getvalue()


def save_figure(fig: Figure, out: Path, stem: str) -> list[Path]:
    """Write `fig` as `out/stem.png` and `out/stem.pdf`; return the paths written."""
    return [write_bytes(out / f"{stem}.{fmt}", figure_bytes(fig, fmt)) for fmt in FIGURE_FORMATS]
