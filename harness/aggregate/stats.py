"""rliable statistics over normalised scores: aggregate metrics with stratified bootstrap 95%
intervals, performance profiles, the probability that SMuCo improves on each baseline, and
an IQM sample-efficiency curve.

Scores are normalised per task by its possible return range, (score - low) / (high - low):
DMC by [0, 1000], SAPIEN by the `return_range` its runs' config.json gives; a task with no
known range is left out and said. rliable 1.2 draws its bootstrap indices from NumPy's
global generator, so every rliable call runs inside `seeded_global_numpy(seed)`, which seeds
that generator and restores its previous state afterwards.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter
from rliable import library as rly
from rliable import metrics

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
from harness.aggregate.table import text_table
from harness.errors import UserError

REFERENCE = "smuco"
"""The algorithm whose probability of improvement over each baseline is reported."""

METRICS = ("IQM", "Median", "Mean", "Optimality gap")
"""The aggregate metrics, in the order rliable's papers show them."""

CURVE_POINTS = 20
"""At most this many frames (evenly spread over the evaluation grid) on the IQM curve."""


@contextmanager
def seeded_global_numpy(seed: int) -> Iterator[None]:
    """Seed NumPy's global generator for one rliable call and restore its state afterwards."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def aggregate_metrics(scores: np.ndarray) -> np.ndarray:
    """IQM, median, mean and optimality gap of a (runs x tasks) matrix of normalised scores."""
    return np.array(
        [
            metrics.aggregate_iqm(scores),
            metrics.aggregate_median(scores),
            metrics.aggregate_mean(scores),
            metrics.aggregate_optimality_gap(scores),
        ]
    )


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) + P(X = Y) / 2 per task, averaged over tasks: rliable's
    `metrics.probability_of_improvement` (the Mann-Whitney U statistic over nx * ny),
    computed by pair counting so that thousands of bootstrap replications stay fast."""
    greater = (x[:, None, :] > y[None, :, :]).mean(axis=(0, 1))
    ties = (x[:, None, :] == y[None, :, :]).mean(axis=(0, 1))
    return float(np.mean(greater + 0.5 * ties))


@dataclass(frozen=True)
class Interval:
    """A point estimate with its 95% stratified bootstrap interval."""

    point: float
    low: float
    high: float


@dataclass(frozen=True)
class ScoreSet:
    """Normalised scores at one frame count: algorithm -> (runs x tasks) matrix."""

    frame: int
    tasks: list[str]
    bounds: dict[str, tuple[float, float]]
    scores: dict[str, np.ndarray]


@dataclass
class StatsResult:
    """Every number `harness stats` reports."""

    frame: int
    seed: int
    reps: int
    tasks: list[str]
    bounds: dict[str, tuple[float, float]]
    runs_per_algo: dict[str, int]
    aggregates: dict[str, dict[str, Interval]] = field(default_factory=dict)
    taus: np.ndarray = field(default_factory=lambda: np.zeros(0))
    profiles: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)
    improvement: dict[str, Interval] = field(default_factory=dict)
    curve: dict[str, list[tuple[int, Interval]]] = field(default_factory=dict)


def _matrix(
    cells: dict[tuple[str, str], Cell],
    algo: str,
    tasks: list[str],
    n: int,
    bounds: dict[str, tuple[float, float]],
) -> np.ndarray:
    """(n x tasks) normalised scores from the first n seeds (by seed id) of every task."""
    columns = []
    for task in tasks:
        low, high = bounds[task]
        columns.append((cells[algo, task].values[:n] - low) / (high - low))
    return np.stack(columns, axis=1)


def normalised_scores(
    runs: list[Run], frame: int, algos: list[str]
) -> tuple[ScoreSet, list[Problem]]:
    """The normalised score matrices of `algos` at `frame`, on the tasks every one of them has.

    rliable needs the same number of runs on every task of an algorithm: an algorithm with
    more seeds on some tasks uses its lowest seed ids up to the fewest any task has (said).
    """
    problems: list[Problem] = []
    cells = cells_at(runs, frame)
    problems.extend(score_problems(cells, frame, runs))
    bounds = {}
    tasks = []
    for task in task_order({r.task for r in runs}):
        found = task_range(task, runs)
        if found is None:
            problems.append(
                Problem("range unknown", task, "no return_range to normalise by: left out")
            )
            continue
        lacking = [a for a in algos if (a, task) not in cells or not cells[a, task].n]
        if lacking:
            problems.append(
                Problem(
                    "excluded",
                    task,
                    f"no score at {frame} frames from {', '.join(lacking)}: left out of the "
                    "statistics",
                )
            )
            continue
        bounds[task] = found
        tasks.append(task)
    if not tasks:
        reached = max(r.frames_reached for r in runs)
        raise UserError(
            f"no task has scores from every algorithm ({', '.join(algos)}) at {frame} frames; "
            f"the runs reach at most {reached} frames: choose --frames or --algos"
        )
    scores = {}
    for algo in algos:
        n = min(cells[algo, t].n for t in tasks)
        extra = [
            f"{t} seeds {list(cells[algo, t].seeds[n:])}" for t in tasks if cells[algo, t].n > n
        ]
        if extra:
            problems.append(
                Problem(
                    "fewer seeds",
                    algo,
                    f"{n} runs per task used (the fewest any task has); left out: "
                    + "; ".join(extra),
                )
            )
        scores[algo] = _matrix(cells, algo, tasks, n, bounds)
    return ScoreSet(frame, tasks, bounds, scores), problems


def _estimates(
    score_dict: dict, func: Callable, seed: int, reps: int
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    with seeded_global_numpy(seed):
        points, intervals = rly.get_interval_estimates(score_dict, func, reps=reps)
    return {k: (np.atleast_1d(points[k]), np.asarray(intervals[k])) for k in score_dict}


def compute_stats(
    runs: list[Run], frame: int, seed: int, reps: int, algos: list[str] | None = None
) -> tuple[StatsResult, list[Problem]]:
    """All statistics at `frame` from the plain runs `runs` (all their algorithms by default),
    with `reps` (at least 1) bootstrap replications drawn under `seed`."""
    present = algo_order({r.algo for r in runs})
    algos = algos or present
    unknown = [a for a in algos if a not in present]
    if unknown:
        raise UserError(
            f"--algos: {', '.join(unknown)} not among the runs; choose from {', '.join(present)}"
        )
    runs = [r for r in runs if r.algo in algos]
    score_set, problems = normalised_scores(runs, frame, algos)
    result = StatsResult(
        frame=frame,
        seed=seed,
        reps=reps,
        tasks=score_set.tasks,
        bounds=score_set.bounds,
        runs_per_algo={a: s.shape[0] for a, s in score_set.scores.items()},
    )
    for algo, (point, ci) in _estimates(score_set.scores, aggregate_metrics, seed, reps).items():
        result.aggregates[algo] = {
            m: Interval(float(point[i]), float(ci[0, i]), float(ci[1, i]))
            for i, m in enumerate(METRICS)
        }
    top = max(float(s.max()) for s in score_set.scores.values())
    result.taus = np.linspace(0.0, max(1.0, np.ceil(top * 10) / 10), 51)
    with seeded_global_numpy(seed):
        profiles, profile_cis = rly.create_performance_profile(
            score_set.scores, result.taus, reps=reps
        )
    for algo in algos:
        ci = np.asarray(profile_cis[algo])
        result.profiles[algo] = (np.asarray(profiles[algo]), ci[0], ci[1])
    if REFERENCE in algos and len(algos) > 1:
        pairs = {
            b: [score_set.scores[REFERENCE], score_set.scores[b]] for b in algos if b != REFERENCE
        }
        for base, (point, ci) in _estimates(pairs, probability_of_improvement, seed, reps).items():
            result.improvement[base] = Interval(float(point[0]), float(ci[0, 0]), float(ci[1, 0]))
    else:
        problems.append(
            Problem(
                "skipped",
                "probability of improvement",
                f"needs {REFERENCE} and at least one baseline among {', '.join(algos)}",
            )
        )
    problems.extend(_sample_efficiency(runs, score_set, result))
    return result, problems


def _sample_efficiency(runs: list[Run], score_set: ScoreSet, result: StatsResult) -> list[Problem]:
    """The IQM curve over the evaluation grid up to the stats frame, on the same tasks."""
    grid = sorted({e.frame for r in runs for e in r.evaluations if e.frame <= score_set.frame})
    if len(grid) > CURVE_POINTS:
        grid = [grid[i] for i in np.linspace(0, len(grid) - 1, CURVE_POINTS).round().astype(int)]
    skipped: dict[str, list[int]] = {}
    cut: dict[str, list[int]] = {}
    for frame in grid:
        cells = cells_at(runs, frame)
        score_dict = {}
        for algo in score_set.scores:
            if all((algo, t) in cells and cells[algo, t].n for t in score_set.tasks):
                counts = [cells[algo, t].n for t in score_set.tasks]
                if min(counts) != max(counts):
                    cut.setdefault(algo, []).append(frame)
                score_dict[algo] = _matrix(
                    cells, algo, score_set.tasks, min(counts), score_set.bounds
                )
            else:
                skipped.setdefault(algo, []).append(frame)
        if not score_dict:
            continue
        iqm = lambda s: np.array([metrics.aggregate_iqm(s)])  # noqa: E731
        for algo, (point, ci) in _estimates(score_dict, iqm, result.seed, result.reps).items():
            interval = Interval(float(point[0]), float(ci[0, 0]), float(ci[1, 0]))
            result.curve.setdefault(algo, []).append((frame, interval))
    problems = [
        Problem(
            "no score",
            f"IQM curve of {algo}",
            f"frames {', '.join(map(str, frames))} left out: some task has no score there",
        )
        for algo, frames in skipped.items()
    ]
    problems += [
        Problem(
            "fewer seeds",
            f"IQM curve of {algo}",
            f"at frames {', '.join(map(str, frames))} tasks have different seed counts: each "
            "uses its lowest seed ids up to the fewest any task has",
        )
        for algo, frames in cut.items()
    ]
    return problems


def stats_rows(result: StatsResult) -> list[list]:
    """The CSV rows (with a header first) of every number in `result`."""
    rows: list[list] = [["section", "metric", "algo", "frame", "tau", "point", "low", "high"]]
    for algo, by_metric in result.aggregates.items():
        for metric, iv in by_metric.items():
            rows.append(["aggregate", metric, algo, result.frame, "", iv.point, iv.low, iv.high])
    for algo, (point, low, high) in result.profiles.items():
        for tau, p, lo, hi in zip(result.taus, point, low, high):
            rows.append(
                ["profile", "fraction of runs above tau", algo, result.frame, tau, p, lo, hi]
            )
    for base, iv in result.improvement.items():
        metric = f"P({REFERENCE} > {base})"
        rows.append(["improvement", metric, base, result.frame, "", iv.point, iv.low, iv.high])
    for algo, points in result.curve.items():
        for frame, iv in points:
            rows.append(["sample_efficiency", "IQM", algo, frame, "", iv.point, iv.low, iv.high])
    return rows


def summary_lines(result: StatsResult) -> list[str]:
    """The metrics table the command prints."""
    lines = [
        f"statistics at {result.frame} frames over {len(result.tasks)} tasks "
        f"({', '.join(result.tasks)}), {result.reps} bootstrap replications, seed {result.seed}",
        "normalised by: "
        + ", ".join(f"{t} [{lo:g}, {hi:g}]" for t, (lo, hi) in result.bounds.items()),
    ]
    for algo, by_metric in result.aggregates.items():
        parts = [f"{m} {iv.point:.3f} [{iv.low:.3f}, {iv.high:.3f}]" for m, iv in by_metric.items()]
        lines.append(f"{algo} ({result.runs_per_algo[algo]} runs/task): " + "; ".join(parts))
    for base, iv in result.improvement.items():
        lines.append(f"P({REFERENCE} > {base}) {iv.point:.3f} [{iv.low:.3f}, {iv.high:.3f}]")
    return lines


def render_text(result: StatsResult) -> str:
    """For a terminal: what was scored, the metrics as a table (point [95% interval]) and
    the probabilities of improvement."""
    header = ["Algorithm", "Runs/task", *METRICS]
    rows = [
        [algo_name(algo), str(result.runs_per_algo[algo])]
        + [f"{iv.point:.3f} [{iv.low:.3f}, {iv.high:.3f}]" for iv in by_metric.values()]
        for algo, by_metric in result.aggregates.items()
    ]
    lines = summary_lines(result)[:2] + text_table(header, rows)
    lines += [
        f"P({REFERENCE} > {base}) {iv.point:.3f} [{iv.low:.3f}, {iv.high:.3f}]"
        for base, iv in result.improvement.items()
    ]
    return "\n".join(lines)


def _colors(algos: list[str]) -> dict[str, str]:
    return {a: f"C{i % 10}" for i, a in enumerate(algos)}


def _intervals_panel(ax, labels: list[str], intervals: list[Interval], colors: list[str]) -> None:
    for y, (iv, color) in enumerate(zip(intervals, colors)):
        ax.plot([iv.low, iv.high], [y, y], color=color, linewidth=6, alpha=0.5)
        ax.plot([iv.point], [y], marker="|", color="black", markersize=12)
    ax.set_yticks(range(len(labels)), labels)
    ax.invert_yaxis()
    ax.grid(axis="x", alpha=0.3)


def stats_figures(result: StatsResult) -> dict[str, Figure]:
    """File stem -> figure: aggregates, performance profiles, improvement, IQM curve."""
    algos = list(result.aggregates)
    colors = _colors(algos)
    names = [algo_name(a) for a in algos]
    figures = {}
    fig = Figure(figsize=(13, 0.5 * len(algos) + 1.6))
    for ax, metric in zip(fig.subplots(1, len(METRICS)), METRICS):
        _intervals_panel(
            ax, names, [result.aggregates[a][metric] for a in algos], [colors[a] for a in algos]
        )
        ax.set_title(metric)
        ax.set_xlabel("normalised score")
    fig.suptitle(f"Aggregate metrics at {frame_label(result.frame)} frames (95% stratified CIs)")
    fig.tight_layout()
    figures["stats_aggregates"] = fig

    fig = Figure(figsize=(6, 4))
    ax = fig.add_subplot()
    for algo, (point, low, high) in result.profiles.items():
        ax.plot(result.taus, point, label=algo_name(algo), color=colors[algo])
        ax.fill_between(result.taus, low, high, color=colors[algo], alpha=0.2, linewidth=0)
    ax.set_xlabel("normalised score τ")
    ax.set_ylabel("fraction of runs with score > τ")
    ax.set_title(f"Performance profiles at {frame_label(result.frame)} frames")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    figures["stats_profiles"] = fig

    if result.improvement:
        bases = list(result.improvement)
        fig = Figure(figsize=(6, 0.5 * len(bases) + 1.4))
        ax = fig.add_subplot()
        _intervals_panel(
            ax,
            [f"P({algo_name(REFERENCE)} > {algo_name(b)})" for b in bases],
            [result.improvement[b] for b in bases],
            [colors[b] for b in bases],
        )
        ax.axvline(0.5, color="grey", linestyle="--", linewidth=1)
        ax.set_xlabel("probability of improvement")
        fig.tight_layout()
        figures["stats_improvement"] = fig

    fig = Figure(figsize=(6, 4))
    ax = fig.add_subplot()
    for algo, points in result.curve.items():
        frames = [f for f, _ in points]
        ax.plot(frames, [iv.point for _, iv in points], label=algo_name(algo), color=colors[algo])
        ax.fill_between(
            frames,
            [iv.low for _, iv in points],
            [iv.high for _, iv in points],
            color=colors[algo],
            alpha=0.2,
            linewidth=0,
        )
    ax.set_xlabel("frames")
    ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: frame_label(int(x))))
    ax.set_ylabel("IQM normalised score")
    ax.set_title("Sample efficiency (IQM, 95% stratified CIs)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    figures["stats_sample_efficiency"] = fig
    return figures
