"""One self-contained HTML page, what the runs have first: the summary, the learning curves
(Figure 4), our Table 2 at the frames the runs reach, the paper's numbers beside the cells we
have (the rest folded away), the ablation Figures 5-6, the rliable statistics and the
problems, with every figure embedded as a PNG data URI so that the page opens from disk in a
browser with no server.
"""

from __future__ import annotations

import base64
import html

from matplotlib.figure import Figure

from harness.aggregate.compare import Comparison, PaperEntry, compare, split_rows
from harness.aggregate.output import figure_bytes
from harness.aggregate.plots import ABLATIONS, make_figure
from harness.aggregate.references import bands_for, ceilings_for
from harness.aggregate.results import (
    FrameChoice,
    Problem,
    Results,
    algo_name,
    choose_frames,
    frame_label,
)
from harness.aggregate.stats import compute_stats, stats_figures, summary_lines
from harness.aggregate.table import TableBlock, build_tables, caption
from harness.errors import UserError

STYLE = """
body { font-family: sans-serif; margin: 2em; max-width: 90em; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
#compare :is(th, td):nth-child(-n+3), #compare-paper-only :is(th, td):nth-child(-n+3) {
  text-align: left;
}
td.best { font-weight: bold; }
td.flag { background: #fde2e2; }
caption { caption-side: bottom; text-align: left; font-size: 0.85em; color: #555; }
img { max-width: 100%; }
details { margin: 1em 0; }
summary { cursor: pointer; color: #333; }
li.problem { font-family: monospace; font-size: 0.85em; }
"""

IMAGE_CHECK = """
window.addEventListener("load", () => {
  const images = Array.from(document.images);
  const shown = images.filter((img) => img.complete && img.naturalWidth > 0);
  images.forEach((img) => { img.dataset.decoded = img.naturalWidth > 0 ? "yes" : "no"; });
  document.getElementById("image-check").textContent =
    `${shown.length} of ${images.length} figures decoded by this browser.`;
});
"""
"""Fills the page's last line with how many embedded figures the browser could decode."""


def _esc(text: object) -> str:
    return html.escape(str(text))


def _image(fig: Figure, alt: str) -> str:
    data = base64.b64encode(figure_bytes(fig, "png")).decode("ascii")
    return (
        f'<figure><img alt="{_esc(alt)}" src="data:image/png;base64,{data}">'
        f"<figcaption>{_esc(alt)}</figcaption></figure>"
    )


def _table_html(block: TableBlock) -> str:
    rows = [
        "<tr><th>Task</th>"
        + "".join(f"<th>{_esc(algo_name(a))}</th>" for a in block.algos)
        + "</tr>"
    ]
    for task in block.tasks:
        cells = []
        for algo in block.algos:
            text = _esc(block.text(algo, task))
            if block.is_best(algo, task):
                cells.append(f'<td class="best"><b>{text}</b></td>')
            else:
                cells.append(f"<td>{text}</td>")
        rows.append(f"<tr><td>{_esc(task)}</td>{''.join(cells)}</tr>")
    return (
        f'<table class="table2" id="table2-{block.frame}">'
        f"<caption>{_esc(caption(block))}</caption>{''.join(rows)}</table>"
    )


def _pair(mean: float | None, std: float | None) -> str:
    if mean is None:
        return "–"
    return f"{mean:.0f}" + (f" ± {std:.0f}" if std is not None else "")


def _compare_html(rows: list[Comparison]) -> str:
    """The rows that have a number of ours, beside the paper's."""
    header = (
        "<tr><th>Frames</th><th>Task</th><th>Algorithm</th><th>Paper</th><th>Ours</th>"
        "<th>Seeds</th><th>Ours − paper</th><th>Flags</th></tr>"
    )
    body = []
    for row in rows:
        paper_class = ' class="flag"' if row.flagged("paper") else ""
        ours_class = ' class="flag"' if row.flagged("our") else ""
        diff = "" if row.diff is None else f"{row.diff:.0f}"
        body.append(
            f"<tr><td>{frame_label(row.steps)}</td><td>{_esc(row.task)}</td>"
            f"<td>{_esc(algo_name(row.algo))}</td><td{paper_class}>{_esc(_pair(row.paper_mean, row.paper_std))}</td>"
            f"<td{ours_class}>{_esc(_pair(row.ours_mean, row.ours_std))}</td>"
            f"<td>{row.ours_seeds}</td><td>{diff}</td><td>{_esc('; '.join(row.flags))}</td></tr>"
        )
    return (
        '<table id="compare">'
        "<caption>Mean ± standard deviation over seeds; red: outside the task's possible "
        f"return range.</caption>{header}{''.join(body)}</table>"
    )


def _paper_only_html(rows: list[Comparison]) -> str:
    """The paper's entries with no number of ours, folded away in a <details> element."""
    header = "<tr><th>Frames</th><th>Task</th><th>Algorithm</th><th>Paper</th><th>Flags</th></tr>"
    body = []
    for row in rows:
        paper_class = ' class="flag"' if row.flagged("paper") else ""
        body.append(
            f"<tr><td>{frame_label(row.steps)}</td><td>{_esc(row.task)}</td>"
            f"<td>{_esc(algo_name(row.algo))}</td><td{paper_class}>{_esc(_pair(row.paper_mean, row.paper_std))}</td>"
            f"<td>{_esc('; '.join(row.flags))}</td></tr>"
        )
    return (
        f'<details id="paper-only"><summary>The paper\'s other {len(rows)} numbers '
        "(cells without a run of ours at that frame count)</summary>"
        '<table id="compare-paper-only"><caption>The paper\'s mean ± standard deviation; red: '
        f"outside the task's possible return range.</caption>{header}{''.join(body)}</table>"
        "</details>"
    )


def _figure_html(
    results: Results, figure: str, seed: int, reps: int, problems: list[Problem]
) -> str:
    """`figure` as an embedded image, or the sentence saying why it is not drawn."""
    title = "Figure 4" if figure == "4" else f"Figure {figure}: {ABLATIONS[figure].title}"
    try:
        tasks = {r.task for r in results.usable}
        bands, ceilings = bands_for(tasks), ceilings_for(tasks)
        fig, found = make_figure(results.usable, figure, seed, reps, bands=bands, ceilings=ceilings)
    except UserError as err:
        return f"<p>{_esc(title)} not drawn: {_esc(err)}</p>"
    problems += found
    return _image(fig, title)


def build_report(
    results: Results, frames: list[int] | None, paper: list[PaperEntry], seed: int, reps: int
) -> tuple[str, list[Problem]]:
    """The HTML page and every problem met while building it.

    The tables are at `frames`, or when None at the frames the runs reach
    (`results.choose_frames`); the statistics at the largest of them. A part that cannot be
    drawn (e.g. an ablation with no runs, statistics with no common task) is replaced by a
    sentence saying why, so the report is always written.
    """
    problems = list(results.problems)
    parts = [f"<h1>smuco-bench results: {_esc(results.root)}</h1>"]
    parts += [f"<p>{_esc(line)}</p>" for line in results.summary_lines()]
    plain = results.plain
    choice = FrameChoice(frames) if frames is not None else choose_frames(plain)

    parts.append('<h2 id="curves">Learning curves</h2>')
    parts.append(_figure_html(results, "4", seed, reps, problems))

    parts.append('<h2 id="scores">Scores (the paper\'s Table 2 layout)</h2>')
    if plain:
        blocks, found = build_tables(plain, choice.frames, choice.note)
        problems += found
        parts += [_table_html(b) for b in blocks]
    else:
        parts.append("<p>No runs without a variant label: no table.</p>")

    parts.append('<h2 id="paper">The paper\'s numbers beside ours</h2>')
    rows, found = compare(plain, paper)
    problems += found
    ours, paper_only = split_rows(rows)
    if ours:
        parts.append(_compare_html(ours))
    else:
        steps = " and ".join(frame_label(s) for s in sorted({e.steps for e in paper}))
        parts.append(
            f"<p>No run of ours has a score at the paper's frame counts ({_esc(steps)}): "
            "nothing to set beside its numbers.</p>"
        )
    if paper_only:
        parts.append(_paper_only_html(paper_only))

    parts.append('<h2 id="ablations">Ablations</h2>')
    parts += [_figure_html(results, figure, seed, reps, problems) for figure in ABLATIONS]

    parts.append('<h2 id="statistics">Statistics (rliable)</h2>')
    try:
        result, found = compute_stats(plain, max(choice.frames), seed, reps)
    except UserError as err:
        parts.append(f"<p>Not computed: {_esc(err)}</p>")
    else:
        problems += found
        parts.append("<ul>" + "".join(f"<li>{_esc(s)}</li>" for s in summary_lines(result)))
        parts.append("</ul>")
        for stem, fig in stats_figures(result).items():
            parts.append(_image(fig, stem.replace("_", " ")))

    unique = list(dict.fromkeys(problems))
    parts.append(f"<h2>Problems ({len(unique)})</h2><ul>")
    parts += [f'<li class="problem">{_esc(p.line())}</li>' for p in unique]
    parts.append("</ul>")
    parts.append(
        f'<p id="image-check">Figures not checked (scripts off).</p><script>{IMAGE_CHECK}</script>'
    )
    page = (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>smuco-bench report</title><style>{STYLE}</style></head><body>\n"
        + "\n".join(parts)
        + "\n</body></html>\n"
    )
    return page, unique
