"""The paper's Table 2 from our runs: tasks by algorithms at given frame counts.

Each cell is the mean ± sample standard deviation over seeds of the per-seed score (the mean
of that seed's K evaluation returns at the frame count; see `Run.score_at` for off-grid
frame counts). The best mean of each row is bold; the number of seeds is shown in a cell
when it differs from the count most cells have.
"""

from __future__ import annotations

import csv
import io
import math
from collections import Counter
from dataclasses import dataclass

from harness.aggregate.results import (
    Cell,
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

FORMATS = {"md": "md", "latex": "tex", "csv": "csv"}
"""Output format -> file extension of `table2_ours.<ext>`."""

MISSING = "–"
"""What a cell without any score shows."""


@dataclass(frozen=True)
class TableBlock:
    """One block of the table: every task and algorithm at one frame count."""

    frame: int
    tasks: list[str]
    algos: list[str]
    cells: dict[tuple[str, str], Cell]
    usual_n: int | None
    best: dict[str, set[str]]
    decimals: dict[str, int]
    note: str = ""
    """Words on why this frame count, for the caption (see `results.choose_frames`)."""

    def cell(self, algo: str, task: str) -> Cell | None:
        """The cell of `algo` on `task`, None when that pair has no run at all."""
        return self.cells.get((algo, task))

    def text(self, algo: str, task: str) -> str:
        """The cell as plain text: 'mean ± std', '(n=k)' when unusual, '–' when empty."""
        cell = self.cell(algo, task)
        if cell is None or cell.n == 0:
            return MISSING
        places = self.decimals[task]
        text = f"{cell.mean:.{places}f}"
        if not math.isnan(cell.std):
            text += f" ± {cell.std:.{places}f}"
        if cell.n != self.usual_n:
            text += f" (n={cell.n})"
        return text

    def is_best(self, algo: str, task: str) -> bool:
        """Whether this cell holds the best mean of its row."""
        return algo in self.best.get(task, set())


def build_tables(
    runs: list[Run], frames: list[int], note: str = ""
) -> tuple[list[TableBlock], list[Problem]]:
    """One block per frame count in `frames` (each captioned with `note`), and the problems
    to report."""
    tasks = task_order({r.task for r in runs})
    algos = algo_order({r.algo for r in runs})
    present = {(r.algo, r.task) for r in runs}
    problems = [
        Problem("missing", f"{algo} on {task}", "no runs")
        for task in tasks
        for algo in algos
        if (algo, task) not in present
    ]
    blocks = []
    for frame in frames:
        cells = cells_at(runs, frame)
        problems.extend(score_problems(cells, frame, runs))
        counts = Counter(c.n for c in cells.values() if c.n)
        usual_n = max(counts, key=lambda n: (counts[n], n)) if counts else None
        for cell in cells.values():
            if cell.n and cell.n != usual_n:
                problems.append(
                    Problem(
                        "fewer seeds" if cell.n < usual_n else "more seeds",
                        f"{cell.algo} on {cell.task} at {frame} frames",
                        f"{cell.n} seeds where most cells have {usual_n}",
                    )
                )
        best = {}
        for task in tasks:
            row = [cells[a, task] for a in algos if (a, task) in cells and cells[a, task].n]
            if row:
                top = max(c.mean for c in row)
                best[task] = {c.algo for c in row if c.mean == top}
        decimals = {t: _decimals(t, runs, cells) for t in tasks}
        blocks.append(TableBlock(frame, tasks, algos, cells, usual_n, best, decimals, note))
    return blocks, problems


def _decimals(task: str, runs: list[Run], cells: dict[tuple[str, str], Cell]) -> int:
    """Whole numbers for returns on a scale of hundreds (as the paper prints), else two places."""
    bounds = task_range(task, runs)
    if bounds is not None:
        return 0 if bounds[1] - bounds[0] >= 100 else 2
    means = [abs(c.mean) for (_, t), c in cells.items() if t == task and c.n]
    return 0 if means and max(means) >= 100 else 2


def caption(block: TableBlock) -> str:
    """The sentence under each block that says what its numbers are."""
    seeds = f"{block.usual_n} seeds per cell unless (n=k) says otherwise; " if block.usual_n else ""
    return (
        f"Scores at {frame_label(block.frame)} frames{block.note}. Each cell: mean ± standard "
        f"deviation over seeds of each seed's mean evaluation return; bold: best mean in the "
        f"row; {seeds}{MISSING}: no score (the command's output says why)."
    )


def text_table(header: list[str], rows: list[list[str]], left: int = 1) -> list[str]:
    """A Markdown table padded into aligned columns, for a terminal: the first `left`
    columns aligned left, the others right."""
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]

    def line(row: list[str]) -> str:
        cells = [
            str(c).ljust(w) if i < left else str(c).rjust(w)
            for i, (c, w) in enumerate(zip(row, widths))
        ]
        return "| " + " | ".join(cells) + " |"

    rule = ["-" * w if i < left else "-" * (w - 1) + ":" for i, w in enumerate(widths)]
    return [line(header), "| " + " | ".join(rule) + " |", *map(line, rows)]


def render_text(blocks: list[TableBlock]) -> str:
    """The table for a terminal: per frame count a title, aligned columns and the caption."""
    parts = []
    for block in blocks:
        header = ["Task", *(algo_name(a) for a in block.algos)]
        rows = [
            [task]
            + [
                f"**{block.text(a, task)}**" if block.is_best(a, task) else block.text(a, task)
                for a in block.algos
            ]
            for task in block.tasks
        ]
        title = f"Scores at {frame_label(block.frame)} frames"
        parts.append("\n".join([title, *text_table(header, rows), caption(block)]))
    return "\n\n".join(parts)


def render_markdown(blocks: list[TableBlock]) -> str:
    """The table as Markdown, one section per frame count."""
    parts = []
    for block in blocks:
        header = ["Task", *(algo_name(a) for a in block.algos)]
        lines = [
            f"## Scores at {frame_label(block.frame)} frames",
            "",
            "| " + " | ".join(header) + " |",
            "| --- |" + " ---: |" * len(block.algos),
        ]
        for task in block.tasks:
            row = [task]
            for algo in block.algos:
                text = block.text(algo, task)
                row.append(f"**{text}**" if block.is_best(algo, task) else text)
            lines.append("| " + " | ".join(row) + " |")
        lines += ["", caption(block), ""]
        parts.append("\n".join(lines))
    return "\n".join(parts)


def _latex_escape(text: str) -> str:
    for char in "\\&%$#_{}":
        text = text.replace(char, "\\" + char)
    return text.replace("±", "$\\pm$").replace("–", "--")


def render_latex(blocks: list[TableBlock]) -> str:
    """The table as LaTeX tabulars (no packages needed), one per frame count."""
    parts = []
    for block in blocks:
        header = " & ".join(["Task", *(_latex_escape(algo_name(a)) for a in block.algos)])
        lines = [
            "\\begin{table}[ht]",
            "\\centering",
            f"\\caption{{{_latex_escape(caption(block))}}}",
            "\\begin{tabular}{l" + "r" * len(block.algos) + "}",
            "\\hline",
            header + " \\\\",
            "\\hline",
        ]
        for task in block.tasks:
            row = [_latex_escape(task)]
            for algo in block.algos:
                text = _latex_escape(block.text(algo, task))
                row.append(f"\\textbf{{{text}}}" if block.is_best(algo, task) else text)
            lines.append(" & ".join(row) + " \\\\")
        lines += ["\\hline", "\\end{tabular}", "\\end{table}", ""]
        parts.append("\n".join(lines))
    return "\n".join(parts)


def render_csv(blocks: list[TableBlock]) -> str:
    """The table in long form: one row per frame count, task and algorithm, full precision."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["frames", "task", "algo", "mean", "std", "n_seeds", "best"])
    for block in blocks:
        for task in block.tasks:
            for algo in block.algos:
                cell = block.cell(algo, task)
                n = cell.n if cell else 0
                mean = "" if not n else repr(cell.mean)
                std = "" if n < 2 else repr(cell.std)
                best = int(block.is_best(algo, task))
                writer.writerow([block.frame, task, algo, mean, std, n, best])
    return buffer.getvalue()


RENDERERS = {"md": render_markdown, "latex": render_latex, "csv": render_csv}
"""Output format -> renderer."""
