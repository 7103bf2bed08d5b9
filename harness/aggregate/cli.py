"""The `table`, `compare`, `plot`, `stats` and `report` subcommands.

`register(subparsers)` adds them to the harness CLI; each handler returns the exit code.
Every command prints a short summary of the runs it read, one line per problem, its table
(table, compare, stats), then the files it wrote (always into `--out`, by default
`DIR/figures/`, atomically). `python -m harness.aggregate.cli` runs them on their own.
"""

from __future__ import annotations

import argparse
import csv
import functools
import io
import sys
from collections.abc import Callable
from pathlib import Path

from harness.aggregate.compare import PAPER_TABLE, compare, load_paper_table
from harness.aggregate.compare import render_csv as compare_csv
from harness.aggregate.compare import render_markdown as compare_markdown
from harness.aggregate.compare import render_text as compare_text
from harness.aggregate.output import write_text
from harness.aggregate.references import REFERENCE_ROOT, bands_for, ceilings_for
from harness.aggregate.results import (
    FrameChoice,
    Problem,
    Results,
    Run,
    choose_frames,
    load_results,
)
from harness.aggregate.table import FORMATS, RENDERERS, build_tables, render_text
from harness.errors import UserError, WriteError, check_folder

# The figure, statistics and report modules load matplotlib and rliable (about 1.5 s), so
# their handlers import them when they run, not when the harness CLI registers its commands.

FIGURE_CHOICES = ("4", "5a", "5b", "5c", "6d", "6e", "all")
"""`plot --figure` values: harness.aggregate.plots.FIGURES, or all of them."""

DEFAULT_REPS = 2000
"""Bootstrap replications unless --reps says otherwise."""

FRAMES_HELP = (
    "the paper's 100k and 500k where the runs reach them, else the last evaluation frame "
    "every run has"
)
"""What a command scores at when --frames is not given (`results.choose_frames`)."""

OUT_DEFAULT = "figures"
"""--out unless given: this folder inside the results folder DIR, never the checkout."""

OUTPUT_SUFFIXES = (".md", ".csv", ".tex", ".png", ".pdf", ".html")
"""What the subcommands write; an `--out` ending in one of them was meant as a file."""


def parse_frames(text: str) -> list[int]:
    """Comma-separated frame counts, with optional k/M suffixes: '100k,500000' -> [100000, 500000]."""
    frames = []
    for token in text.split(","):
        token = token.strip()
        scale = {"k": 1_000, "m": 1_000_000}.get(token[-1:].lower(), 1)
        number = token[:-1] if scale > 1 else token
        try:
            value = float(number) * scale
        except ValueError:
            value = -1.0
        if not value.is_integer() or value < 0:
            raise UserError(
                f"--frames: {token!r} is not a frame count; give comma-separated counts "
                "such as 100000,500000 (or 100k,500k)"
            )
        frames.append(int(value))
    return frames


def _print_problems(problems: list[Problem]) -> None:
    unique = list(dict.fromkeys(problems))
    if unique:
        print(f"{len(unique)} problems:")
        for problem in unique:
            print(f"  - {problem.line()}")
    else:
        print("no problems found")


def _load(args: argparse.Namespace) -> Results:
    results = load_results(args.dir)
    for line in results.summary_lines():
        print(line)
    return results


def _plain(results: Results) -> list[Run]:
    if not results.plain:
        raise UserError(
            f"no usable runs without a variant label under '{results.root}': "
            "table, compare and stats use plain (non-ablation) runs"
        )
    return results.plain


def _frames(args: argparse.Namespace) -> list[int] | None:
    """--frames parsed, or None when not given (the runs then choose)."""
    return None if args.frames is None else parse_frames(args.frames)


def _reps(value: int) -> int:
    if value < 1:
        raise UserError(f"--reps {value}: give a positive number of bootstrap replications")
    return value


def run_table(args: argparse.Namespace) -> int:
    """`harness table`: our Table 2 at the given frame counts."""
    frames = _frames(args)
    results = _load(args)
    runs = _plain(results)
    choice = FrameChoice(frames) if frames is not None else choose_frames(runs)
    blocks, problems = build_tables(runs, choice.frames, choice.note)
    _print_problems(results.problems + problems)
    print()
    print(render_text(blocks))
    print()
    path = Path(args.out) / f"table2_ours.{FORMATS[args.format]}"
    write_text(path, RENDERERS[args.format](blocks))
    print(f"wrote {path}")
    return 0


def run_compare(args: argparse.Namespace) -> int:
    """`harness compare`: our numbers beside the paper's, with range flags."""
    paper = load_paper_table(args.paper)
    results = _load(args)
    rows, problems = compare(_plain(results), paper)
    _print_problems(results.problems + problems)
    paired = sum(r.paper_mean is not None and r.ours_mean is not None for r in rows)
    paper_flags = sum(r.flagged("paper") for r in rows)
    our_flags = sum(r.flagged("our") for r in rows)
    print(
        f"{len(rows)} rows, {paired} with both numbers; out of range: "
        f"{paper_flags} of the paper's, {our_flags} of ours"
    )
    print()
    print(compare_text(rows))
    print()
    out = Path(args.out)
    for path, text in (
        (out / "compare.md", compare_markdown(rows)),
        (out / "compare.csv", compare_csv(rows)),
    ):
        write_text(path, text)
        print(f"wrote {path}")
    return 0


def run_plot(args: argparse.Namespace) -> int:
    """`harness plot`: Figure 4 or an ablation figure (or all of them) as PNG and PDF."""
    from harness.aggregate.output import save_figure
    from harness.aggregate.plots import FIGURES, make_figure

    reps = _reps(args.reps)
    results = _load(args)
    references = []
    if args.reference is not None:
        if not args.reference.is_dir():
            raise UserError(f"--reference '{args.reference}' is not a folder of reference runs")
        references = [r for r in load_results(args.reference).plain if r.variant == ""]
    tasks = {r.task for r in results.usable}
    bands = bands_for(tasks, args.random_policy)
    ceilings = ceilings_for(tasks, args.random_policy)
    figures = FIGURES if args.figure == "all" else (args.figure,)
    problems: list[Problem] = list(results.problems)
    written = []
    for figure in figures:
        try:
            fig, found = make_figure(
                results.usable, figure, args.seed, reps, references, bands, ceilings
            )
        except UserError as err:
            if args.figure != "all":
                raise
            problems.append(Problem("not drawn", f"figure {figure}", str(err)))
            continue
        problems += found
        written += save_figure(fig, Path(args.out), f"figure{figure}")
    _print_problems(problems)
    for path in written:
        print(f"wrote {path}")
    return 0


def run_stats(args: argparse.Namespace) -> int:
    """`harness stats`: rliable metrics, profiles, improvement and IQM curve."""
    from harness.aggregate.output import save_figure
    from harness.aggregate.stats import compute_stats, stats_figures, stats_rows
    from harness.aggregate.stats import render_text as stats_text

    frames = _frames(args)
    if frames is not None and len(frames) != 1:
        raise UserError(f"--frames {args.frames!r}: stats takes one frame count, e.g. 500000")
    algos = [a.strip() for a in args.algos.split(",")] if args.algos else None
    reps = _reps(args.reps)
    results = _load(args)
    runs = _plain(results)
    if frames is None:
        chosen = [r for r in runs if algos is None or r.algo in algos]
        frames = choose_frames(chosen).frames[-1:]
    result, problems = compute_stats(runs, frames[0], args.seed, reps, algos)
    _print_problems(results.problems + problems)
    print()
    print(stats_text(result))
    print()
    out = Path(args.out)
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerows(stats_rows(result))
    written = [write_text(out / "stats.csv", buffer.getvalue())]
    for stem, fig in stats_figures(result).items():
        written += save_figure(fig, out, stem)
    for path in written:
        print(f"wrote {path}")
    return 0


def run_report(args: argparse.Namespace) -> int:
    """`harness report`: one self-contained HTML page."""
    from harness.aggregate.report import build_report

    frames = _frames(args)
    reps = _reps(args.reps)
    paper = load_paper_table(args.paper)
    results = _load(args)
    page, problems = build_report(results, frames, paper, args.seed, reps)
    _print_problems(problems)
    path = write_text(Path(args.out) / "report.html", page)
    print(f"wrote {path}")
    return 0


def _into_out(handler: Callable[[argparse.Namespace], int]) -> Callable[..., int]:
    """`handler`, with `--out` defaulting to DIR/figures, after a check that `--out` can be
    the folder it writes into."""

    @functools.wraps(handler)
    def checked(args: argparse.Namespace) -> int:
        if args.out is None:
            args = argparse.Namespace(**{**vars(args), "out": str(Path(args.dir) / OUT_DEFAULT)})
        check_folder("--out", args.out, OUTPUT_SUFFIXES)
        return handler(args)

    return checked


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "dir", metavar="DIR", help="results folder (searched for seed_*/config.json)"
    )
    parser.add_argument("--out", default=None, help=f"output folder (default: DIR/{OUT_DEFAULT})")


def _bootstrap(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=0, help="bootstrap seed (default: 0)")
    parser.add_argument(
        "--reps",
        type=int,
        default=DEFAULT_REPS,
        help=f"bootstrap replications (default: {DEFAULT_REPS})",
    )


def _paper(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--paper",
        default=str(PAPER_TABLE),
        help="the paper's Table 2 as CSV (default: paper_figures/paper_table2.csv)",
    )


def run_validate(args: argparse.Namespace) -> int:
    """`harness validate`: each seed against the random policy's band, each algorithm against
    DrQ's committed curve; exit 1 when an algorithm does not learn."""
    from harness.aggregate.validate import validate

    against = args.against or args.reference / "validation"
    lines, learns = validate(Path(args.dir), args.reference, against)
    print("\n".join(lines))
    return 1 if args.check and not learns else 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the table, compare, plot, stats, report and validate subcommands to `subparsers`."""
    table = subparsers.add_parser("table", help="the paper's Table 2 from our runs")
    _common(table)
    table.add_argument(
        "--frames", help=f"comma-separated frame counts, one block each (default: {FRAMES_HELP})"
    )
    table.add_argument("--format", choices=tuple(FORMATS), default="md", help="default: md")
    table.set_defaults(func=_into_out(run_table))

    comp = subparsers.add_parser("compare", help="our numbers beside the paper's Table 2")
    _common(comp)
    _paper(comp)
    comp.set_defaults(func=_into_out(run_compare))

    plot = subparsers.add_parser("plot", help="Figure 4 or an ablation figure as PNG and PDF")
    _common(plot)
    plot.add_argument("--figure", choices=FIGURE_CHOICES, default="4", help="default: 4")
    plot.add_argument(
        "--reference",
        type=Path,
        help="figure 4: also draw these runs (e.g. results/reference/demo), dashed, in their "
        "algorithm's colour",
    )
    plot.add_argument(
        "--random-policy",
        type=Path,
        default=REFERENCE_ROOT,
        help="figure 4: draw the random policy's band of each task that has "
        "random-policy/<suite>/<task>.csv here, and the scripted policy's mean where "
        f"scripted-policy/<suite>/<task>.csv is (default {REFERENCE_ROOT})",
    )
    _bootstrap(plot)
    plot.set_defaults(func=_into_out(run_plot))

    stats = subparsers.add_parser("stats", help="rliable aggregate statistics")
    _common(stats)
    stats.add_argument(
        "--frames",
        help=f"the frame count to score at (default: the largest of {FRAMES_HELP})",
    )
    stats.add_argument(
        "--algos", default="", help="comma-separated algorithm ids (default: all found)"
    )
    _bootstrap(stats)
    stats.set_defaults(func=_into_out(run_stats))

    report = subparsers.add_parser("report", help="one self-contained HTML report")
    _common(report)
    report.add_argument(
        "--frames",
        help=f"table frame counts; stats use the largest (default: {FRAMES_HELP})",
    )
    _paper(report)
    _bootstrap(report)
    report.set_defaults(func=_into_out(run_report))

    check = subparsers.add_parser(
        "validate",
        help="does each algorithm learn: its returns beside the committed reference runs, each "
        "seed against the random policy's band",
    )
    check.add_argument("dir", type=Path, help="a results folder, e.g. of --study validation")
    check.add_argument(
        "--reference",
        type=Path,
        default=REFERENCE_ROOT,
        help="the committed references: random-policy/<suite>/<task>.csv and the reference "
        f"runs (default {REFERENCE_ROOT})",
    )
    check.add_argument(
        "--against",
        type=Path,
        help="the reference runs to show beside DIR's (default: REFERENCE/validation)",
    )
    check.add_argument(
        "--check", action="store_true", help="exit 1 when an algorithm does not learn"
    )
    check.set_defaults(func=run_validate)


def main(argv: list[str] | None = None) -> int:
    """Run one aggregation subcommand on its own; a UserError becomes one line and exit 2."""
    parser = argparse.ArgumentParser(prog="python -m harness.aggregate.cli")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (UserError, WriteError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
