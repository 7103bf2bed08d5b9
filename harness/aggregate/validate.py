"""`harness validate DIR`: does each algorithm in DIR learn its task?

Every number comes from run folders and committed files alone (harness.aggregate.references):

- **A returns table** per task: each evaluation frame of DIR's runs, each algorithm's seed mean
  ± std, beside the same algorithm's reference runs and DrQ's (`--against`, by default the
  committed validation study) at the same frames.
- **A success table** per task that reports success (SAPIEN's eval.csv rows carry
  `success_once` and `success_at_end`): the share of the seeds' evaluation episodes that
  succeed at their last step and at some step, at each frame.
- **The ceiling**, where a scripted policy's returns are committed (SAPIEN): their mean and
  spread, beside the band.
- **Against the random policy.** Its episode returns on the task give the band in which a
  K-episode evaluation of a policy no better than random falls 95% of the time: mean ± 1.96
  sd / sqrt(K), K being the run's `eval_episodes`. A seed is *above* the band when both of its
  last two evaluations are above the upper edge; an algorithm *learns* when every seed is.
- **Against DrQ's curve** at the same two frames, as a ratio of seed means: DrQ is the
  strongest baseline of the paper that the harness reproduces on a CPU.

With `--check` the exit code is 1 when an algorithm does not learn, so a script can gate on it.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.aggregate.references import Band, load_band, load_ceiling
from harness.aggregate.results import (
    Run,
    algo_name,
    algo_order,
    frame_label,
    load_results,
    task_order,
)
from harness.errors import UserError

REFERENCE_ALGO = "drq"


@dataclass(frozen=True)
class SeedVerdict:
    """One seed's last two evaluations against the random band's upper edge."""

    run: Run
    frames: tuple[int, ...]
    scores: tuple[float, ...]
    upper: float

    @property
    def above(self) -> bool:
        return len(self.scores) == 2 and all(s > self.upper for s in self.scores)

    def line(self) -> str:
        shown = ", ".join(f"{s:.0f} at {frame_label(f)}" for f, s in zip(self.frames, self.scores))
        if len(self.scores) < 2:
            where = "fewer than two evaluations"
        elif self.above:
            where = f"both above the random band (upper edge {self.upper:.0f})"
        else:
            where = f"not both above the random band (upper edge {self.upper:.0f})"
        state = "" if self.run.state == "done" else f" ({self.run.state})"
        minutes = training_minutes(self.run)
        took = "" if minutes is None else f"; {minutes:.0f} min of training"
        return f"seed {self.run.seed}: {shown or 'no evaluation'}: {where}{state}{took}"


def training_minutes(run: Run) -> float | None:
    """Minutes spent in training episodes (evaluations and checkpoints not counted): the sum
    over train.csv's rows of the episode's frames over its frames per second."""
    try:
        with open(run.path / "train.csv", newline="") as f:
            rows = [(int(r["frame"]), float(r["fps"])) for r in csv.DictReader(f)]
    except (OSError, KeyError, ValueError):
        return None
    seconds, before = 0.0, 0
    for frame, fps in rows:
        if fps > 0:
            seconds += (frame - before) / fps
        before = frame
    return seconds / 60 if rows else None


def seed_verdict(run: Run, band: Band) -> SeedVerdict:
    last = run.evaluations[-2:]
    k = run.eval_episodes or (len(last[-1].returns) if last else 1)
    scores = tuple(e.mean for e in last)
    return SeedVerdict(run, tuple(e.frame for e in last), scores, band.edges(k)[1])


def _scores(runs: list[Run], frame: int) -> list[float]:
    return [v for r in runs if (v := r.score_at(frame).value) is not None]


def _cell(values: list[float]) -> str:
    if not values:
        return "–"
    if len(values) == 1:
        return f"{values[0]:.0f}"
    return f"{np.mean(values):.0f} ± {np.std(values, ddof=1):.0f}"


def _table(columns: list[tuple[str, list[Run]]], frames: list[int], value) -> list[str]:
    """Rows of `value(runs, frame)` per column at each frame, aligned as plain text."""
    rows = [["frames", *(name for name, _ in columns)]]
    for frame in frames:
        rows.append([frame_label(frame), *(value(runs, frame) for _, runs in columns)])
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    return ["  ".join(cell.rjust(w) for cell, w in zip(row, widths)) for row in rows]


def returns_table(columns: list[tuple[str, list[Run]]], frames: list[int]) -> list[str]:
    """Rows of seed means ± std per column at each frame."""
    return _table(columns, frames, lambda runs, frame: _cell(_scores(runs, frame)))


def _success_rates(runs: list[Run], frame: int) -> tuple[float, float] | None:
    """The share of the runs' episodes at `frame` that succeed at their last step and at some
    step; None where none of them reports success."""
    flags = [
        e.success for r in runs for e in r.evaluations if e.frame == frame and e.success is not None
    ]
    if not flags:
        return None
    pooled = np.concatenate(flags)
    return float(pooled[:, 1].mean()), float(pooled[:, 0].mean())


def _success_cell(runs: list[Run], frame: int) -> str:
    rates = _success_rates(runs, frame)
    return "–" if rates is None else f"{rates[0]:.2f} / {rates[1]:.2f}"


def success_table(columns: list[tuple[str, list[Run]]], frames: list[int]) -> list[str]:
    """Rows of the share of the seeds' evaluation episodes that succeed, at their last step and
    at some step, per column at each frame (tasks that report success: SAPIEN)."""
    return _table(columns, frames, _success_cell)


def _against_ceiling(runs: list[Run], frame: int, ceiling: Band | None) -> list[str]:
    """At the last evaluation: the seed mean as a share of the scripted policy's mean, and the
    share of episodes that succeed, where the task has a ceiling or reports success."""
    out = []
    scores = _scores(runs, frame)
    if ceiling and scores:
        out.append(
            f"seed mean over the scripted policy's: {np.mean(scores) / ceiling.mean:.2f} "
            f"at {frame_label(frame)}"
        )
    rates = _success_rates(runs, frame)
    if rates is not None:
        out.append(
            f"success at {frame_label(frame)}: {rates[0]:.2f} of the episodes at their last "
            f"step, {rates[1]:.2f} at some step"
        )
    return out


def _verdict(learns: bool, runs: list[Run], frame: int) -> str:
    if not learns:
        return "does not clear the random band at its last two evaluations on every seed"
    if _success_rates(runs, frame) == (0.0, 0.0):
        # Above the random policy on the dense reward, which pays for reaching alone.
        return (
            "leaves the random band (every seed above it at its last two evaluations) but has "
            f"not learnt the task: no episode of its evaluation at {frame_label(frame)} succeeds"
        )
    return "learns the task: every seed above the random band at its last two evaluations"


def _seed_count(runs: list[Run]) -> str:
    return f"{len(runs)} seed" + ("s" if len(runs) != 1 else "")


def _against_drq(runs: list[Run], frames: tuple[int, ...], drq: list[Run]) -> str:
    if not drq:
        if runs[0].algo == REFERENCE_ALGO:
            return f"no other {algo_name(REFERENCE_ALGO)} runs on this task to compare with"
        return f"no {algo_name(REFERENCE_ALGO)} reference runs on this task"
    parts = []
    for frame in frames:
        ours, ref = _scores(runs, frame), _scores(drq, frame)
        if not ours or not ref or not np.mean(ref):
            parts.append(f"no {algo_name(REFERENCE_ALGO)} reference at {frame_label(frame)}")
            continue
        parts.append(f"{np.mean(ours) / np.mean(ref):.2f} at {frame_label(frame)}")
    return f"seed mean over {algo_name(REFERENCE_ALGO)}'s reference: " + ", ".join(parts)


def _shown(path: Path) -> str:
    """`path` relative to the working folder when it lies inside it (stable output)."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def validate(root: Path, reference_root: Path, against: Path) -> tuple[list[str], bool]:
    """The lines `harness validate` prints, and whether every algorithm learns."""
    results = load_results(root)
    lines = results.summary_lines() + [p.line() for p in dict.fromkeys(results.problems)]
    runs = results.plain
    if not runs:
        raise UserError(f"no usable runs without a variant label under '{root}'")
    if not against.is_dir():
        raise UserError(f"--against '{against}' is not a folder of reference runs")
    mine = {r.path.resolve() for r in runs}
    # DIR's own runs are not their own references (DIR may be the reference folder itself)
    reference = [r for r in load_results(against).plain if r.path.resolve() not in mine]
    lines.append(f"references: {_shown(against)} ({len(reference)} other runs)")
    every_learns = True
    for task in task_order({r.task for r in runs}):
        band = load_band(reference_root, task)
        on_task = [r for r in runs if r.task == task]
        algos = algo_order({r.algo for r in on_task})
        ref_on_task = [r for r in reference if r.task == task]
        columns: list[tuple[str, list[Run]]] = []
        for algo in algos:
            columns.append((algo_name(algo), [r for r in on_task if r.algo == algo]))
            same = [r for r in ref_on_task if r.algo == algo]
            if same:
                columns.append((f"{algo_name(algo)} ref", same))
        drq = [r for r in ref_on_task if r.algo == REFERENCE_ALGO]
        if drq and REFERENCE_ALGO not in algos:
            columns.append((f"{algo_name(REFERENCE_ALGO)} ref", drq))
        k = max(r.eval_episodes or 1 for r in on_task)
        low, high = band.edges(k)
        frames = sorted({e.frame for r in on_task for e in r.evaluations})
        lines += ["", f"{task}: {band.line()}; its {k}-episode band is {low:.0f}-{high:.0f}"]
        ceiling = load_ceiling(reference_root, task)
        if ceiling:
            lines.append(
                f"the scripted policy (it reads the true state: the ceiling) scores "
                f"{ceiling.mean:.1f} ± {ceiling.std:.1f} per episode ({ceiling.episodes} episodes)"
            )
        lines.append("evaluation return, mean ± std over seeds (ref: the reference runs):")
        lines += ["  " + row for row in returns_table(columns, frames)]
        if any(e.success is not None for r in on_task for e in r.evaluations):
            lines.append(
                "success, share of the seeds' evaluation episodes (at the last step / at some step):"
            )
            lines += ["  " + row for row in success_table(columns, frames)]
        for algo in algos:
            group = sorted((r for r in on_task if r.algo == algo), key=lambda r: r.seed)
            verdicts = [seed_verdict(r, band) for r in group]
            learns = all(v.above for v in verdicts)
            every_learns &= learns
            last = max((v.frames for v in verdicts), key=len)
            lines.append(f"{algo_name(algo)} ({_seed_count(group)}):")
            lines += ["  " + v.line() for v in verdicts]
            lines.append("  " + _against_drq(group, last, drq))
            lines += ["  " + line for line in _against_ceiling(group, last[-1], ceiling)]
            lines.append(f"  verdict: {algo_name(algo)} " + _verdict(learns, group, last[-1]))
    return lines, every_learns
