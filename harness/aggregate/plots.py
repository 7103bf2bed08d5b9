"""Figure 4 (learning curves per task) and the ablation Figures 5a-c and 6d-e.

A curve is the mean over seeds of the per-seed score at each evaluation frame, with a 95%
percentile bootstrap band over seeds (seeds resampled with replacement, `reps` times, from a
NumPy generator seeded by `seed`). Ablation figures use SMuCo runs on dmc/walker-walk,
grouped by the agent config values the figure varies, with every other ablation key held
at the reference setting (the most common setting among the plain runs).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter

from harness.aggregate.references import Band
from harness.aggregate.results import (
    Problem,
    Run,
    algo_name,
    algo_order,
    frame_label,
    task_order,
)
from harness.errors import UserError
from tasks import ABLATION_TASK

ABLATION_KEYS = (
    "use_rec",
    "use_ll",
    "use_tc",
    "seq_len",
    "num_views",
    "view_generator",
    "view_size",
)
"""SMuCo agent config keys that the ablation sweeps vary."""

GENERATORS = {
    "crop": "Random crop",
    "grayscale": "Grayscale",
    "rotate": "Rotate",
    "color_jitter": "Color jitter",
}
"""View generators of Figure 6d, in the paper's order, with their display names (the keys are
algorithms.common.augment.VIEW_GENERATORS, which the aggregation may not import; a test checks
that they match)."""


def _loss_label(values: tuple) -> str:
    terms = [name for name, on in zip(("REC", "LL", "TC"), values) if on]
    return "+".join(terms) if terms else "no loss term"


def _loss_order(values: tuple) -> tuple:
    return (sum(bool(v) for v in values), _loss_label(values))


def _number_order(values: tuple) -> tuple:
    value = values[0]
    numeric = isinstance(value, int | float)
    return (not numeric, value if numeric else 0, str(value))


def _generator_order(values: tuple) -> tuple:
    names = list(GENERATORS)
    return (names.index(values[0]) if values[0] in names else len(names), str(values[0]))


@dataclass(frozen=True)
class Ablation:
    """One ablation figure: the agent config keys it varies and how it labels each setting."""

    figure: str
    keys: tuple[str, ...]
    title: str
    label: Callable[[tuple], str]
    order: Callable[[tuple], tuple]


ABLATIONS = {
    "5a": Ablation("5a", ("use_rec", "use_ll", "use_tc"), "Loss terms", _loss_label, _loss_order),
    "5b": Ablation("5b", ("seq_len",), "Sequence length T", lambda v: f"T={v[0]}", _number_order),
    "5c": Ablation("5c", ("num_views",), "Number of views V", lambda v: f"V={v[0]}", _number_order),
    "6d": Ablation(
        "6d",
        ("view_generator",),
        "View generator",
        lambda v: GENERATORS.get(v[0], str(v[0])),
        _generator_order,
    ),
    "6e": Ablation("6e", ("view_size",), "View size", lambda v: f"{v[0]}×{v[0]}", _number_order),
}
"""Figure id -> ablation."""

FIGURES = ("4", *ABLATIONS)
"""Every figure `plot --figure` can draw."""


@dataclass(frozen=True)
class Curve:
    """A learning curve: mean and 95% bootstrap band over seeds at each frame."""

    label: str
    frames: np.ndarray
    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray
    seeds: np.ndarray


def learning_curve(
    runs: list[Run], label: str, where: str, rng: np.random.Generator, reps: int
) -> tuple[Curve, list[Problem]]:
    """The curve of `runs` (seeds of one setting) on the union of their evaluation frames.

    Each seed contributes its score at a frame by `Run.score_at`, so a seed that has not
    reached a frame drops out there; the number of seeds behind each point is kept.
    """
    grid = sorted({e.frame for r in runs for e in r.evaluations})
    problems = []
    frames, means, lows, highs, counts = [], [], [], [], []
    for frame in grid:
        values = np.array([v for r in runs if (v := r.score_at(frame).value) is not None])
        if not len(values):
            continue
        boot = values[rng.integers(0, len(values), size=(reps, len(values)))].mean(axis=1)
        frames.append(frame)
        means.append(values.mean())
        lows.append(np.percentile(boot, 2.5))
        highs.append(np.percentile(boot, 97.5))
        counts.append(len(values))
    counts_array = np.array(counts)
    if len(counts) and counts_array.min() != counts_array.max():
        fewer = [f for f, n in zip(frames, counts) if n < counts_array.max()]
        shown = ", ".join(map(str, fewer[:5])) + (", ..." if len(fewer) > 5 else "")
        problems.append(
            Problem(
                "fewer seeds",
                where,
                f"{counts_array.min()}-{counts_array.max()} seeds per point; fewer at frames "
                f"{shown}",
            )
        )
    if not all(_evaluated_on(run, grid) for run in runs):
        problems.append(
            Problem(
                "off grid",
                where,
                "seeds have different evaluation frames: each point uses a seed's last "
                "evaluation within one interval",
            )
        )
    curve = Curve(
        label, np.array(frames), np.array(means), np.array(lows), np.array(highs), counts_array
    )
    return curve, problems


def _evaluated_on(run: Run, grid: list[int]) -> bool:
    """Whether `run` has an evaluation at every frame of `grid` up to its last one."""
    own = [e.frame for e in run.evaluations]
    return not own or set(own) == {f for f in grid if f <= own[-1]}


def _draw(ax, curve: Curve, color) -> None:
    ax.plot(curve.frames, curve.mean, label=curve.label, color=color, linewidth=1.5)
    ax.fill_between(curve.frames, curve.low, curve.high, color=color, alpha=0.2, linewidth=0)


def _decorate(ax, title: str) -> None:
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("frames")
    ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: frame_label(int(x))))
    ax.grid(alpha=0.3)


def _colors(n: int) -> list[str]:
    return [f"C{i % 10}" for i in range(n)]


def _draw_band(ax, band: Band, runs: list[Run]) -> None:
    """The random policy's 95% band for an evaluation of the runs' episode count."""
    k = max(r.eval_episodes or 1 for r in runs)
    low, high = band.edges(k)
    ax.axhspan(
        low,
        high,
        color="0.5",
        alpha=0.18,
        linewidth=0,
        label=f"random policy ({k}-episode 95% band)",
    )
    ax.axhline(band.mean, color="0.4", linewidth=0.8, linestyle=":")


def figure4(
    runs: list[Run],
    seed: int,
    reps: int,
    references: list[Run] | None = None,
    bands: dict[str, Band] | None = None,
    ceilings: dict[str, Band] | None = None,
) -> tuple[Figure, list[Problem]]:
    """Figure 4: one panel per task, one curve per algorithm (plain runs only).

    `references`: runs drawn dashed in their algorithm's colour beside the runs (up to the
    runs' last frame); `bands`: the random policy's band per task, drawn in grey; `ceilings`:
    the scripted policy's mean return per task, a dash-dotted grey line."""
    references, bands, ceilings = references or [], bands or {}, ceilings or {}
    if not runs:
        raise UserError("figure 4 needs runs without a variant label; none found")
    rng = np.random.default_rng(seed)
    tasks = task_order({r.task for r in runs})
    algos = algo_order({r.algo for r in runs})
    colors = dict(zip(algos, _colors(len(algos))))
    ncols = min(4, len(tasks))
    nrows = math.ceil(len(tasks) / ncols)
    fig = Figure(figsize=(4 * ncols, 3 * nrows + 0.8), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    problems = []
    for ax, task in zip(axes, tasks):
        on_task = [r for r in runs if r.task == task]
        if task in bands:
            _draw_band(ax, bands[task], on_task)
        if task in ceilings:
            ax.axhline(
                ceilings[task].mean,
                color="0.3",
                linewidth=1.0,
                linestyle="-.",
                label="scripted policy (true state)",
            )
        last = max(r.frames_reached for r in on_task)
        for algo in algos:
            group = [r for r in on_task if r.algo == algo]
            if not group:
                continue
            where = f"figure 4: {algo} on {task}"
            curve, found = learning_curve(group, algo_name(algo), where, rng, reps)
            problems.extend(found)
            if len(curve.frames):
                _draw(ax, curve, colors[algo])
            else:
                problems.append(Problem("no score", where, "no complete evaluation to plot"))
            ref = [r for r in references if r.task == task and r.algo == algo]
            if ref:
                label = f"{algo_name(algo)} (reference)"
                curve, _ = learning_curve(ref, label, where + " (reference)", rng, reps)
                shown = curve.frames <= last
                ax.plot(
                    curve.frames[shown],
                    curve.mean[shown],
                    label=label,
                    color=colors[algo],
                    linewidth=1.2,
                    linestyle="--",
                )
        _decorate(ax, task)
        ax.set_ylabel("episode return")
    for ax in axes[len(tasks) :]:
        fig.delaxes(ax)
    labels_seen: dict[str, object] = {}
    for ax in fig.axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            labels_seen.setdefault(label, handle)
    handles = list(labels_seen.values())
    fig.legend(handles, list(labels_seen), loc="outside lower center", ncol=min(len(handles), 7))
    fig.suptitle("Figure 4: evaluation return (mean, 95% bootstrap band over seeds)")
    return fig, problems


def _hashable(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


def ablation_groups(
    runs: list[Run], ablation: Ablation
) -> tuple[dict[tuple, list[Run]], list[Problem]]:
    """SMuCo dmc/walker-walk runs grouped by the ablation's keys, the other keys held fixed."""
    where = f"figure {ablation.figure}"
    candidates = [r for r in runs if r.algo == "smuco" and r.task == ABLATION_TASK]
    if not candidates:
        raise UserError(f"figure {ablation.figure} needs SMuCo runs on {ABLATION_TASK}; none found")
    problems = []
    complete = []
    for run in candidates:
        lacking = [k for k in ABLATION_KEYS if k not in run.agent]
        if lacking:
            problems.append(
                Problem(
                    "excluded",
                    where,
                    f"run {run.variant or '(plain)'} seed {run.seed}: agent config lacks {lacking}",
                )
            )
        else:
            complete.append(run)
    others = [k for k in ABLATION_KEYS if k not in ablation.keys]

    def setting(run: Run, keys: list[str] | tuple[str, ...]) -> tuple:
        return tuple(_hashable(run.agent[k]) for k in keys)

    pool = [r for r in complete if r.variant == ""] or complete
    if not pool:
        return {}, problems
    reference = Counter(setting(r, others) for r in pool).most_common(1)[0][0]
    groups: dict[tuple, list[Run]] = {}
    for run in complete:
        if setting(run, others) == reference:
            groups.setdefault(setting(run, ablation.keys), []).append(run)
    left = len(complete) - sum(len(g) for g in groups.values())
    if left:
        problems.append(
            Problem(
                "other ablation",
                where,
                f"{left} runs differ from the reference setting "
                f"({dict(zip(others, reference))}) in keys this figure does not vary: not drawn",
            )
        )
    if len(groups) == 1:
        only = ablation.label(next(iter(groups)))
        problems.append(
            Problem("one setting", where, f"only {only} found: {'/'.join(ablation.keys)} not swept")
        )
    ordered = dict(sorted(groups.items(), key=lambda item: ablation.order(item[0])))
    return ordered, problems


def ablation_figure(
    runs: list[Run], figure: str, seed: int, reps: int
) -> tuple[Figure, list[Problem]]:
    """One ablation figure (5a, 5b, 5c, 6d or 6e): one curve per setting."""
    ablation = ABLATIONS[figure]
    groups, problems = ablation_groups(runs, ablation)
    if not groups:
        raise UserError(f"figure {figure}: no SMuCo run on {ABLATION_TASK} has its ablation keys")
    rng = np.random.default_rng(seed)
    fig = Figure(figsize=(5.5, 4))
    ax = fig.add_subplot()
    for (values, group), color in zip(groups.items(), _colors(len(groups))):
        label = ablation.label(values)
        where = f"figure {figure}: {label}"
        curve, found = learning_curve(group, label, where, rng, reps)
        problems.extend(found)
        if len(curve.frames):
            _draw(ax, curve, color)
    _decorate(ax, f"Figure {figure}: {ablation.title} (SMuCo, {ABLATION_TASK})")
    ax.set_ylabel("episode return")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig, problems


def make_figure(
    runs: list[Run],
    figure: str,
    seed: int,
    reps: int,
    references: list[Run] | None = None,
    bands: dict[str, Band] | None = None,
    ceilings: dict[str, Band] | None = None,
) -> tuple[Figure, list[Problem]]:
    """Draw `figure` ('4' from plain runs, with `references`, random `bands` and scripted
    `ceilings` if given; an ablation from all usable runs)."""
    if figure == "4":
        plain = [r for r in runs if r.variant == ""]
        return figure4(plain, seed, reps, references, bands, ceilings)
    return ablation_figure(runs, figure, seed, reps)
