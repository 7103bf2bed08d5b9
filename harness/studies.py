"""The paper's experiments as named sweeps: `harness run --study NAME` launches each.

A study is a grid: algorithms x tasks x points x seeds, where a point is a set of config
overrides. `table2` grows with the harness (every algorithm in ALGORITHMS, every task of every
suite in SUITES); the ablations are SMuCo on dmc/walker-walk (Section 4.4, Figures 5 and 6).

The figures themselves are images that the paper's text does not carry; the grid values below
are what the text states (T up to 15 and 20, view sizes 32/64/128/256, four generators, every
combination of the three loss terms) filled in with the settings named in each comment.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

from algorithms.common.augment import VIEW_GENERATORS
from algorithms.smuco.agent import SMuCoConfig
from tasks import ABLATION_TASK

LOSS_TERMS = ("use_rec", "use_ll", "use_tc")
"""Figure 5a: L_REC, L_LL and L_TC of Eq. 8, each on or off (all off is no objective)."""
SEQ_LENS = (1, 5, 10, 15, 20)
"""Figure 5b, T. The text names 15 and 20 ("as T increases from 15 to 20"); 10 is Table 1's
value; 1 (no sequence) and 5 fill the range below it."""
NUM_VIEWS = (1, 2, 5, 10, 15, 20)
"""Figure 5c, V. The text gives no values; 10 is Table 1's, 1 is a single view, 2 the most
DRIBO handles, 5/15/20 fill the range around 10."""
VIEW_SIZES = (32, 64, 128, 256)
"""Figure 6e: "different size of views [32, 64, 128, 256]" (Section 4.4)."""
RENDER_PER_VIEW = (SMuCoConfig().render_size, SMuCoConfig().view_size)
"""(render, view): Figure 6e renders each point at view_size * render / view pixels, SMuCo's
default render size over its default view size, so every view is the same share of the
image. A fixed render size cannot hold a 256-pixel view."""


@dataclass(frozen=True)
class Study:
    name: str
    what: str
    """One line: what the study reproduces."""
    algos: tuple[str, ...] | None
    """Algorithms; None means every algorithm the harness has."""
    tasks: tuple[str, ...] | None
    """Task ids; None means every task of every suite the harness has."""
    points: tuple[dict, ...] = ({},)
    """Config overrides per grid point; ({},) is the plain run."""
    seeds: int = 5
    """The paper averages over 5 seeds (Section 4.1, Table 1)."""
    preset: str | None = None
    """The preset the study runs with unless --preset says otherwise; None: paper."""
    frames: int | None = None
    """The budget unless --frames says otherwise; None: the preset's."""
    executor: str | None = None
    """The executor unless --executor says otherwise; None: inline."""


def _loss_points() -> tuple[dict, ...]:
    combos = [c for n in (1, 2, 3) for c in itertools.combinations(LOSS_TERMS, n)]
    return tuple({term: term in combo for term in LOSS_TERMS} for combo in combos)


def _view_size_points() -> tuple[dict, ...]:
    render, view = RENDER_PER_VIEW
    return tuple({"view_size": s, "render_size": s * render // view} for s in VIEW_SIZES)


def _ablation(name: str, what: str, points) -> Study:
    return Study(name, what, ("smuco",), (ABLATION_TASK,), tuple(points))


_FIG5 = {
    "fig5a": _ablation("fig5a", "Figure 5a: SMuCo's loss-term combinations", _loss_points()),
    "fig5b": _ablation(
        "fig5b", "Figure 5b: SMuCo's sequence length T", ({"seq_len": t} for t in SEQ_LENS)
    ),
    "fig5c": _ablation(
        "fig5c", "Figure 5c: SMuCo's number of views V", ({"num_views": v} for v in NUM_VIEWS)
    ),
}
_FIG6 = {
    "fig6d": _ablation(
        "fig6d",
        "Figure 6d: SMuCo's view generators",
        # Figure 6d: Random Crop, Grayscale, Rotate, Color Jitter (Section 4.4).
        ({"view_generator": g} for g in VIEW_GENERATORS),
    ),
    "fig6e": _ablation("fig6e", "Figure 6e: SMuCo's view sizes", _view_size_points()),
}


def _union(name: str, what: str, parts: dict[str, Study]) -> Study:
    points = [p for study in parts.values() for p in study.points]
    return _ablation(name, what, points)


VALIDATION_TASK = "dmc/cartpole-swingup"
VALIDATION_FRAMES = 100_000
"""The validation study's budget: the largest round budget whose measured time fits 75 minutes
a run with two runs on two cores (DrQ's cpu preset, docs/validation.md gives the times)."""

STUDIES: dict[str, Study] = {
    "table2": Study(
        "table2",
        "Table 2 and Figure 4: every algorithm on every task suite of the harness",
        None,
        None,
    ),
    **_FIG5,
    **_FIG6,
    "fig5": _union("fig5", "Figure 5a-c", _FIG5),
    "fig6": _union("fig6", "Figure 6d-e", _FIG6),
    "ablations": _union("ablations", "Figures 5a-c and 6d-e", _FIG5 | _FIG6),
    "validation": Study(
        "validation",
        "does each algorithm learn: cartpole-swingup, cpu preset, 2 seeds, one per core",
        None,
        (VALIDATION_TASK,),
        seeds=2,
        preset="cpu",
        frames=VALIDATION_FRAMES,
        executor="local",
    ),
}
