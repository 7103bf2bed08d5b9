"""Our numbers beside the paper's Table 2, with the difference and range checks.

A number is flagged when it cannot be an episode return of its task: a mean outside the
task's possible return range, or a standard deviation above half that range's width (the
largest spread values inside the range can have). The paper's numbers are checked the same
way as ours. The range is a run's `return_range` from config.json, DMC's [0, 1000] when no
run of a DMC task says otherwise, and unknown (said, not flagged) otherwise.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

from harness.aggregate.results import (
    PAPER_TASKS,
    Problem,
    Run,
    algo_name,
    algo_order,
    cells_at,
    frame_label,
    score_problems,
    task_order,
    task_range,
)
from harness.aggregate.table import text_table
from harness.errors import UserError

PAPER_TABLE = Path(__file__).resolve().parents[2] / "paper_figures" / "paper_table2.csv"
"""The paper's Table 2 shipped with the project (steps,task,algo,mean,std)."""


@dataclass(frozen=True)
class PaperEntry:
    """One number pair of the paper's Table 2."""

    steps: int
    task: str
    algo: str
    mean: float
    std: float


@dataclass(frozen=True)
class Comparison:
    """One (frame count, task, algorithm) with the paper's numbers, ours, and the flags."""

    steps: int
    task: str
    algo: str
    paper_mean: float | None
    paper_std: float | None
    ours_mean: float | None
    ours_std: float | None
    ours_seeds: int
    bounds: tuple[float, float] | None
    flags: list[str] = field(default_factory=list)

    @property
    def diff(self) -> float | None:
        """Ours minus the paper's mean, when both exist."""
        if self.paper_mean is None or self.ours_mean is None:
            return None
        return self.ours_mean - self.paper_mean

    def flagged(self, which: str) -> bool:
        """Whether the number named `which` (e.g. 'paper mean', 'our std') is flagged."""
        return any(f.startswith(which) for f in self.flags)


def load_paper_table(path: str | Path = PAPER_TABLE) -> list[PaperEntry]:
    """Read the paper's Table 2 transcription (columns steps,task,algo,mean,std)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"paper table '{path}' does not exist; pass --paper PATH to a CSV")
    with path.open(newline="") as file:
        reader = csv.DictReader(file)
        if not {"steps", "task", "algo", "mean", "std"} <= set(reader.fieldnames or ()):
            raise UserError(f"paper table '{path}' needs the columns steps,task,algo,mean,std")
        try:
            return [
                PaperEntry(int(r["steps"]), r["task"], r["algo"], float(r["mean"]), float(r["std"]))
                for r in reader
            ]
        except (TypeError, ValueError) as err:
            raise UserError(f"paper table '{path}' has a bad number: {err}") from None


def _check(
    label: str,
    mean: float | None,
    std: float | None,
    bounds: tuple[float, float] | None,
    flags: list[str],
) -> None:
    if bounds is None:
        return
    low, high = bounds
    if mean is not None and not low <= mean <= high:
        flags.append(f"{label} mean {mean:g} outside [{low:g}, {high:g}]")
    if std is not None and not math.isnan(std) and std > (high - low) / 2:
        flags.append(f"{label} std {std:g} above half the range ({(high - low) / 2:g})")


def compare(runs: list[Run], paper: list[PaperEntry]) -> tuple[list[Comparison], list[Problem]]:
    """Pair every paper entry with our cell at the same frame count, plus our extra cells."""
    by_key = {(e.steps, e.task, e.algo): e for e in paper}
    steps_list = sorted({e.steps for e in paper})
    problems: list[Problem] = []
    ours = {}
    for steps in steps_list:
        cells = cells_at(runs, steps)
        problems.extend(score_problems(cells, steps, runs))
        for (algo, task), cell in cells.items():
            ours[steps, task, algo] = cell
    tasks = task_order({k[1] for k in by_key} | {k[1] for k in ours})
    algos = algo_order({k[2] for k in by_key} | {k[2] for k in ours})
    rows = []
    unknown = set()
    for steps in steps_list:
        for task in tasks:
            for algo in algos:
                entry, cell = by_key.get((steps, task, algo)), ours.get((steps, task, algo))
                if entry is None and cell is None:
                    continue
                bounds = task_range(task, runs)
                if bounds is None:
                    unknown.add(task)
                has_ours = cell is not None and cell.n > 0
                row = Comparison(
                    steps=steps,
                    task=task,
                    algo=algo,
                    paper_mean=entry.mean if entry else None,
                    paper_std=entry.std if entry else None,
                    ours_mean=cell.mean if has_ours else None,
                    ours_std=cell.std if has_ours and cell.n >= 2 else None,
                    ours_seeds=cell.n if cell else 0,
                    bounds=bounds,
                )
                _check("paper", row.paper_mean, row.paper_std, bounds, row.flags)
                _check("our", row.ours_mean, row.ours_std, bounds, row.flags)
                for flag in row.flags:
                    problems.append(
                        Problem("out of range", f"{algo} on {task} at {steps} frames", flag)
                    )
                rows.append(row)
    for task in task_order(unknown):
        problems.append(
            Problem(
                "range unknown",
                task,
                "no run gives return_range and the suite has no known bound: not range-checked",
            )
        )
    absent = [t for t in PAPER_TASKS if t not in tasks]
    if absent:
        problems.append(Problem("missing", "paper table", f"no entries for {', '.join(absent)}"))
    return rows, problems


def split_rows(rows: list[Comparison]) -> tuple[list[Comparison], list[Comparison]]:
    """The rows with a number of ours, and the paper's entries without one."""
    ours = [r for r in rows if r.ours_mean is not None]
    return ours, [r for r in rows if r.ours_mean is None and r.paper_mean is not None]


def render_text(rows: list[Comparison]) -> str:
    """For a terminal: the rows with a number of ours in aligned columns (⚠ marks a flagged
    number), and how many of the paper's entries have none."""
    ours, rest = split_rows(rows)
    lines = []
    if ours:
        header = ["Task", "Algorithm", "Frames", "Paper", "Ours", "Seeds", "Ours − paper"]
        body = [
            [
                row.task,
                algo_name(row.algo),
                frame_label(row.steps),
                _pair(row.paper_mean, row.paper_std, row.flagged("paper")),
                _pair(row.ours_mean, row.ours_std, row.flagged("our")),
                str(row.ours_seeds),
                _number(row.diff),
            ]
            for row in ours
        ]
        lines += text_table(header, body, left=2)
    else:
        lines.append("no number of ours at the paper's frame counts")
    if rest:
        lines.append(f"{len(rest)} entries of the paper's have no number of ours (in compare.md)")
    return "\n".join(lines)


def _number(value: float | None) -> str:
    return "" if value is None or math.isnan(value) else f"{value:.0f}"


def render_markdown(rows: list[Comparison]) -> str:
    """The comparison as a Markdown table; a flagged number carries a warning sign."""
    lines = [
        "| Frames | Task | Algorithm | Paper | Ours | Seeds | Ours − paper | Flags |",
        "| ---: | --- | --- | ---: | ---: | ---: | ---: | --- |",
    ]
    for row in rows:
        lines.append(
            "| "
            + " | ".join(
                [
                    str(row.steps),
                    row.task,
                    algo_name(row.algo),
                    _pair(row.paper_mean, row.paper_std, row.flagged("paper")),
                    _pair(row.ours_mean, row.ours_std, row.flagged("our")),
                    str(row.ours_seeds),
                    _number(row.diff),
                    "; ".join(row.flags),
                ]
            )
            + " |"
        )
    lines += [
        "",
        "Paper and ours: mean ± standard deviation over seeds. ⚠ marks a number outside the "
        "task's possible return range (or a standard deviation above half of it).",
        "",
    ]
    return "\n".join(lines)


def _pair(mean: float | None, std: float | None, flagged: bool) -> str:
    if mean is None:
        return "–"
    text = _number(mean) + (f" ± {_number(std)}" if std is not None else "")
    return f"⚠ {text}" if flagged else text


def render_csv(rows: list[Comparison]) -> str:
    """The comparison as CSV with full precision and the flags joined by '; '."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(
        [
            "steps",
            "task",
            "algo",
            "paper_mean",
            "paper_std",
            "ours_mean",
            "ours_std",
            "ours_seeds",
            "diff",
            "range_low",
            "range_high",
            "flags",
        ]
    )
    for row in rows:
        low, high = row.bounds if row.bounds else ("", "")
        values = [row.paper_mean, row.paper_std, row.ours_mean, row.ours_std]
        writer.writerow(
            [row.steps, row.task, row.algo]
            + ["" if v is None else repr(v) for v in values]
            + [row.ours_seeds, "" if row.diff is None else repr(row.diff), low, high]
            + ["; ".join(row.flags)]
        )
    return buffer.getvalue()
