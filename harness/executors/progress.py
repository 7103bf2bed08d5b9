"""Live progress of the runs an executor is training: one line per run, read from its folder.

    drq dmc/cartpole-swingup seed 0    12000/50000 frames  41 frames/s  return 187.3  15m27s left
    smuco dmc/cartpole-swingup seed 0   4000/50000 frames  starting

The numbers come from each run's status.json (through `store.RunFolder.record`), which the
loop rewrites at every training episode's end: the frames trained, that episode's frames/s and
the last evaluation's return; time left is the frames still to train over those frames/s. On
a terminal the lines are redrawn in place (carriage return and ANSI cursor-up / erase-down)
every `refresh` seconds, and the executor's own messages (`say`) print above them; when the
stream is not a terminal (a log file, a pipe) the lines are printed every `every` seconds.
`Progress(enabled=False)` (`harness run --no-progress`) prints the messages alone.
"""

from __future__ import annotations

import contextlib
import math
import shutil
import sys
import threading
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TextIO

from harness import store

EVERY_SECONDS = 30.0
"""Seconds between the progress lines printed when the stream is not a terminal."""
REFRESH_SECONDS = 1.0
"""Seconds between redraws on a terminal."""


def duration(seconds: float) -> str:
    """`42s`, `3m05s`, `1h57m`."""
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds}s"
    if seconds < 3600:
        return f"{seconds // 60}m{seconds % 60:02d}s"
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"


def line(record: store.RunRecord, label_width: int = 0) -> str:
    """One run's progress: its label, frames trained of its budget, frames/s, the last
    evaluation's return and the time left (or `starting` until an episode ended, `done`);
    during a pretraining phase, its updates done of their number instead."""
    label = record.label.ljust(label_width)
    if record.frames_trained is None:
        return f"{label}  starting"
    total = record.frames_total
    width = len(str(total)) if total else 0
    parts = [label, f"{record.frames_trained:>{width}}/{total or '?'} frames"]
    pre_done, pre_total = record.status.get("pretrain_done"), record.status.get("pretrain_total")
    if record.state == "running" and pre_total and pre_done is not None and pre_done < pre_total:
        # The loop's pretraining phase: representation updates, no frames (harness.loop).
        return "  ".join([*parts, f"pretraining {pre_done}/{pre_total} updates"])
    fps = record.fps if record.state == "running" else None  # else an earlier process's
    if fps:
        parts.append(f"{fps:.0f} frames/s" if fps >= 10 else f"{fps:.1f} frames/s")
    if record.last_return is not None:
        parts.append(f"return {record.last_return:.1f}")
    if record.state == "done":
        parts.append("done")
    elif not fps:
        parts.append("starting")
    elif total:
        parts.append(f"{duration(max(total - record.frames_trained, 0) / fps)} left")
    return "  ".join(parts)


def lines(records: list[store.RunRecord]) -> list[str]:
    """One line per run, their labels padded to one width."""
    width = max((len(r.label) for r in records), default=0)
    return [line(r, width) for r in records]


class Progress:
    """The progress lines of one executor, on `stream`; `enabled=False` prints only `say`."""

    def __init__(
        self,
        stream: TextIO | None = None,
        *,
        enabled: bool = True,
        every: float = EVERY_SECONDS,
        refresh: float = REFRESH_SECONDS,
    ) -> None:
        self.stream = stream or sys.stdout
        self.enabled = enabled
        self.terminal = enabled and self.stream.isatty()
        self.tick = (refresh if self.terminal else every) if enabled else math.inf
        """Seconds between two renderings: how long a waiting executor may sleep."""
        self._due = time.monotonic() + (0.0 if self.terminal else self.tick)
        self._shown: list[str] = []
        """The lines on the terminal now (below the messages)."""
        self._lock = threading.Lock()

    def show(self, paths: Iterable[Path]) -> None:
        """Renders the runs in `paths` when the next rendering is due; cheap otherwise."""
        if not self.enabled or time.monotonic() < self._due:
            return
        self._due = time.monotonic() + self.tick
        text = lines([store.RunFolder(p).record() for p in paths])
        with self._lock:
            if self.terminal:
                self._draw(self._fit(text))
            elif text:
                self.stream.write("".join(f"{t}\n" for t in text))
                self.stream.flush()

    def say(self, text: str) -> None:
        """Prints an executor's message; on a terminal in place of the progress lines, which
        the next `show` draws again below it (without the run the message may have ended)."""
        with self._lock:
            self._draw([])
            self.stream.write(f"{text}\n")
            self.stream.flush()
            if self.terminal:
                self._due = 0.0

    def close(self) -> None:
        """Takes the progress lines off the terminal."""
        with self._lock:
            self._draw([])

    @contextlib.contextmanager
    def follow(self, paths: list[Path]) -> Iterator[None]:
        """Renders `paths` from a thread while the block runs (the inline executor trains in
        this one)."""
        if not self.enabled:
            yield
            return
        stop = threading.Event()

        def render() -> None:
            while True:
                self.show(paths)
                if stop.wait(min(self.tick, 0.2)):
                    return

        thread = threading.Thread(target=render, name="progress", daemon=True)
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join()
            self.close()

    def _fit(self, text: list[str]) -> list[str]:
        """The lines cut to the terminal's width and, less one line, its height: a line that
        wrapped or scrolled away could not be redrawn in place."""
        columns, rows = shutil.get_terminal_size()
        room = max(rows - 2, 1)
        if len(text) > room:
            text = text[: room - 1] + [f"... and {len(text) - room + 1} more running"]
        return [t[: max(columns - 1, 1)] for t in text]

    def _draw(self, text: list[str]) -> None:
        """Replaces the lines shown on the terminal by `text` (the caller holds the lock)."""
        if self.terminal and text != self._shown:
            erase = f"\r\033[{len(self._shown)}A\033[J" if self._shown else ""
            self.stream.write(erase + "".join(f"{t}\n" for t in text))
            self._shown = text
        self.stream.flush()
