"""Discovery and loading of a results store, with a report of everything that was odd.

Runs are found and their states read by the results store (`store.records`), exactly as
`harness status` and the executors read them; a run is counted when it has a `config.json`,
and its algorithm, task, seed and variant come from that file, never from the path. Each run's `eval.csv` is read into
complete evaluations (one mean return per evaluation frame). Problems (failed runs, a
half-written last line, a partial evaluation, a missing status) become `Problem`s that the
commands print; none is dropped silently.
"""

from __future__ import annotations

import csv
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from harness import store
from harness.errors import UserError
from tasks import DMC_RANGE, PAPER_TASKS  # the paper's Table 2 rows and DMC's return range

PAPER_ALGOS = ("drq", "rad", "dreamerv2", "pisac", "slac", "dribo", "smuco")
"""The paper's Table 2 columns, in its order."""

ALGO_NAMES = {
    "drq": "DrQ",
    "rad": "RAD",
    "dreamerv2": "DreamerV2",
    "pisac": "PI-SAC",
    "slac": "SLAC",
    "dribo": "DRIBO",
    "smuco": "SMuCo",
}
"""Display names of the paper's algorithms; other ids are shown as they are."""

PAPER_FRAMES = (100_000, 500_000)
"""The frame counts of the paper's Table 2 (it counts steps; we compare at as many frames)."""

STATES = store.STATES
_STATE_NOTES = {
    "running": "still running: {done}/{total} frames",
    "stopped": "not finished and not running: {done}/{total} frames (rerun to resume)",
    "queued": "queued on Slurm, not started",
    "pending": "not started",
    "lost": "{error}: {done}/{total} frames",
    "broken": "{error}",
}


@dataclass(frozen=True)
class Problem:
    """One thing a command noticed and reports: what kind, where, and what it did about it."""

    kind: str
    where: str
    message: str

    def line(self) -> str:
        """The one-line form the commands print."""
        return f"{self.kind}: {self.where}: {self.message}"


@dataclass(frozen=True)
class Evaluation:
    """One complete evaluation: the K episode returns recorded at one frame count."""

    frame: int
    returns: np.ndarray
    success: np.ndarray | None = None
    """(K, 2) booleans: each episode's `success_once` and `success_at_end`; None where the task
    reports no success (DMC's rows leave both columns empty)."""

    @property
    def mean(self) -> float:
        """The per-seed score: the mean of the K episode returns."""
        return float(np.mean(self.returns))


@dataclass(frozen=True)
class Lookup:
    """A run's score at a requested frame count, or why there is none."""

    value: float | None
    eval_frame: int | None
    reason: str


@dataclass(frozen=True)
class Run:
    """One seed of one algorithm (and variant) on one task, as read from its folder."""

    path: Path
    algo: str
    variant: str
    task: str
    suite: str
    seed: int
    state: str
    error: str | None
    frames_done: int | None
    frames_total: int | None
    eval_every: int | None
    eval_episodes: int | None
    return_range: tuple[float, float] | None
    agent: dict[str, Any]
    evaluations: tuple[Evaluation, ...]

    @property
    def frames_reached(self) -> int:
        """How far training is known to have got: status, last evaluation, or a done budget."""
        known = [self.frames_done or 0]
        if self.evaluations:
            known.append(self.evaluations[-1].frame)
        if self.state == "done" and self.frames_total:
            known.append(self.frames_total)
        return max(known)

    @property
    def interval(self) -> int | None:
        """The evaluation interval in frames: from config, else the median gap on disk."""
        if self.eval_every:
            return self.eval_every
        if len(self.evaluations) >= 2:
            gaps = np.diff([e.frame for e in self.evaluations])
            return int(np.median(gaps))
        return None

    def score_at(self, frame: int) -> Lookup:
        """The per-seed score at `frame`.

        The evaluation at `frame` if there is one; else the last evaluation before `frame`
        when it lies less than one evaluation interval before it (an off-grid request) and
        the run has reached `frame`; else no score, with the reason.
        """
        if not self.evaluations:
            return Lookup(None, None, "no complete evaluation")
        if self.frames_reached < frame:
            return Lookup(None, None, f"has reached {self.frames_reached} frames, not {frame}")
        before = [e for e in self.evaluations if e.frame <= frame]
        if not before:
            return Lookup(None, None, f"no evaluation at or before frame {frame}")
        last = before[-1]
        if last.frame == frame:
            return Lookup(last.mean, last.frame, "on grid")
        interval = self.interval
        if interval is not None and frame - last.frame < interval:
            return Lookup(last.mean, last.frame, f"off grid: evaluation at {last.frame} used")
        return Lookup(
            None,
            None,
            f"no evaluation within one interval ({interval}) before frame {frame}; "
            f"last at {last.frame}",
        )


@dataclass
class Results:
    """Every run found under a results folder, and the problems met while reading them."""

    root: Path
    runs: list[Run]
    problems: list[Problem] = field(default_factory=list)

    @property
    def usable(self) -> list[Run]:
        """Runs whose numbers may be used: every run except failed ones."""
        return [r for r in self.runs if r.state != "failed"]

    @property
    def plain(self) -> list[Run]:
        """Usable runs without a variant label: the Table 2 / Figure 4 / stats runs."""
        return [r for r in self.usable if r.variant == ""]

    def summary_lines(self) -> list[str]:
        """A short summary of what was read."""
        states = Counter(r.state for r in self.runs)
        algos = sorted({r.algo for r in self.runs})
        tasks = sorted({r.task for r in self.runs})
        lines = [
            f"read {len(self.runs)} runs from {self.root}: {len(algos)} algorithms "
            f"({', '.join(algos)}), {len(tasks)} tasks",
            "states: "
            + ", ".join(f"{states[s]} {s}" for s in STATES if states[s])
            + (" (failed runs are left out of every number)" if states["failed"] else ""),
        ]
        variants = [r for r in self.usable if r.variant]
        if variants:
            lines.append(
                f"{len(variants)} runs carry a variant label (ablations): they are left out "
                "of table, compare and stats, and used by plot --figure 5a/5b/5c/6d/6e"
            )
        return lines


def task_range(task: str, runs: list[Run]) -> tuple[float, float] | None:
    """The possible return range of `task`: from its runs' config, else DMC's [0, 1000]."""
    for run in runs:
        if run.task == task and run.return_range is not None:
            return run.return_range
    if task.startswith("dmc/"):
        return DMC_RANGE
    return None


def algo_order(algos: set[str] | list[str]) -> list[str]:
    """The paper's algorithm order first, then any others alphabetically."""
    present = set(algos)
    return [a for a in PAPER_ALGOS if a in present] + sorted(present - set(PAPER_ALGOS))


def task_order(tasks: set[str] | list[str]) -> list[str]:
    """The paper's task order first, then any others alphabetically."""
    present = set(tasks)
    return [t for t in PAPER_TASKS if t in present] + sorted(present - set(PAPER_TASKS))


def algo_name(algo: str) -> str:
    """The display name of an algorithm id."""
    return ALGO_NAMES.get(algo, algo)


def frame_label(frame: int) -> str:
    """A compact frame count: 100000 -> '100k', 1500000 -> '1.5M'."""
    if frame >= 1_000_000 and frame % 100_000 == 0:
        return f"{frame / 1_000_000:g}M"
    if frame >= 1000 and frame % 1000 == 0:
        return f"{frame // 1000}k"
    return str(frame)


def load_results(root: str | Path) -> Results:
    """Find and read every run under `root`.

    Raises UserError when `root` is not a folder or holds no run at all.
    """
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"results folder '{root}' does not exist or is not a folder")
    problems: list[Problem] = []
    runs: list[Run] = []
    seen: dict[tuple[str, str, str, int], Path] = {}
    for record in store.records(root):
        folder = record.path
        where = _relative(folder, root)
        if record.config is None:
            problems.append(_no_config(record, where))
            continue
        run = _load_run(record, where, problems)
        if run is None:
            continue
        key = (run.algo, run.variant, run.task, run.seed)
        if key in seen:
            problems.append(
                Problem(
                    "duplicate",
                    where,
                    f"same algo/variant/task/seed as {_relative(seen[key], root)}: ignored",
                )
            )
            continue
        seen[key] = folder
        runs.append(run)
    if not runs:
        raise UserError(
            f"no runs found under '{root}': expected folders "
            "<algo>/<suite>/<task>/seed_<k>/ holding config.json"
        )
    return Results(root=root, runs=runs, problems=problems)


def _no_config(record: store.RunRecord, where: str) -> Problem:
    if record.state == "failed":
        return Problem(
            "failed", where, f"run failed ({record.error or 'no error given'}): left out"
        )
    if record.state in ("pending", "queued", "running"):
        return Problem(record.state, where, "not started: no config.json yet")
    return Problem(record.state, where, "no readable config.json: not counted as a run")


def _relative(path: Path, root: Path) -> str:
    try:
        return str(path.relative_to(root))
    except ValueError:
        return str(path)


def _load_run(record: store.RunRecord, where: str, problems: list[Problem]) -> Run | None:
    folder, config = record.path, record.config
    algo, task, seed = config.get("algo"), config.get("task"), config.get("seed")
    if not isinstance(algo, str) or not isinstance(task, str) or not isinstance(seed, int):
        problems.append(
            Problem("unreadable", where, "config.json lacks algo/task (str) or seed (int); ignored")
        )
        return None
    suite = config.get("suite") if isinstance(config.get("suite"), str) else task.split("/")[0]
    variant = config.get("variant") if isinstance(config.get("variant"), str) else ""
    train = config.get("train") if isinstance(config.get("train"), dict) else {}
    agent = config.get("agent") if isinstance(config.get("agent"), dict) else {}
    return_range = _parse_range(config.get("return_range"))
    if return_range is None and suite == "dmc":
        return_range = DMC_RANGE
    eval_episodes = _positive_int(train.get("eval_episodes"))
    state, error = record.state, record.error
    frames_done = record.frames_done if isinstance(record.frames_done, int) else None
    frames_total = _positive_int(train.get("frames")) or _positive_int(record.frames_total)
    evaluations = _load_evaluations(folder / "eval.csv", where, eval_episodes, problems)
    if state == "failed":
        problems.append(
            Problem("failed", where, f"run failed ({error or 'no error given'}): left out")
        )
    elif state != "done":
        problems.append(
            Problem(
                state,
                where,
                _STATE_NOTES[state].format(done=frames_done or 0, total=frames_total, error=error),
            )
        )
    if return_range is not None:
        _check_returns(evaluations, return_range, where, problems)
    return Run(
        path=folder,
        algo=algo,
        variant=variant,
        task=task,
        suite=suite,
        seed=seed,
        state=state,
        error=error,
        frames_done=frames_done,
        frames_total=frames_total,
        eval_every=_positive_int(train.get("eval_every_frames")),
        eval_episodes=eval_episodes,
        return_range=return_range,
        agent=agent,
        evaluations=evaluations,
    )


def _positive_int(value: Any) -> int | None:
    if isinstance(value, int) and not isinstance(value, bool) and value > 0:
        return value
    return None


def _parse_range(value: Any) -> tuple[float, float] | None:
    if not isinstance(value, list | tuple) or len(value) != 2:
        return None
    try:
        low, high = float(value[0]), float(value[1])
    except (TypeError, ValueError):
        return None
    if not (math.isfinite(low) and math.isfinite(high) and low < high):
        return None
    return low, high


def _load_evaluations(
    path: Path, where: str, eval_episodes: int | None, problems: list[Problem]
) -> tuple[Evaluation, ...]:
    if not path.is_file():
        problems.append(Problem("missing", where, "no eval.csv: no evaluations"))
        return ()
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        problems.append(Problem("unreadable", where, f"eval.csv: {err}"))
        return ()
    lines = text.splitlines()
    if not lines:
        problems.append(Problem("missing", where, "eval.csv is empty: no evaluations"))
        return ()
    if not text.endswith("\n") and len(lines) > 1:
        problems.append(
            Problem(
                "truncated",
                where,
                f"last line of eval.csv is half-written (no line end): {lines[-1]!r} ignored",
            )
        )
        lines = lines[:-1]
    header = next(csv.reader([lines[0]]))
    columns = {name.strip(): i for i, name in enumerate(header)}
    if not {"frame", "episode", "return"} <= columns.keys():
        problems.append(
            Problem("unreadable", where, f"eval.csv header {header} lacks frame,episode,return")
        )
        return ()
    rows: dict[int, dict[int, float]] = {}
    successes: dict[int, dict[int, tuple[bool, bool] | None]] = {}
    duplicates = 0
    malformed = []
    needed = max(columns["frame"], columns["episode"], columns["return"])
    for lineno, fields in enumerate(csv.reader(lines[1:]), start=2):
        parsed = _parse_row(fields, columns, needed)
        if parsed is None:
            malformed.append((lineno, fields))
            continue
        frame, episode, value = parsed
        duplicates += episode in rows.setdefault(frame, {})
        rows[frame][episode] = value
        successes.setdefault(frame, {})[episode] = _parse_success(fields, columns)
    if malformed:
        lineno, fields = malformed[0]
        problems.append(
            Problem(
                "malformed",
                where,
                f"{len(malformed)} eval.csv lines ignored (first: line {lineno} {fields})",
            )
        )
    if duplicates:
        problems.append(
            Problem("duplicate", where, f"{duplicates} repeated (frame, episode) rows: last kept")
        )
    expected = eval_episodes or max((len(r) for r in rows.values()), default=0)
    evaluations = []
    partial = {}
    for frame in sorted(rows):
        returns = rows[frame]
        if len(returns) < expected:
            partial[frame] = len(returns)
            continue
        flags = list(successes[frame].values())
        success = None if None in flags else np.array(flags, dtype=bool).reshape(-1, 2)
        evaluations.append(
            Evaluation(frame, np.array(list(returns.values()), dtype=float), success)
        )
    if partial:
        detail = ", ".join(f"frame {f}: {k}" for f, k in partial.items())
        problems.append(
            Problem(
                "partial",
                where,
                f"{len(partial)} evaluations with fewer than {expected} episodes left out "
                f"({detail})",
            )
        )
    return tuple(evaluations)


def _parse_row(
    fields: list[str], columns: dict[str, int], needed: int
) -> tuple[int, int, float] | None:
    if len(fields) <= needed:
        return None
    try:
        frame_value = float(fields[columns["frame"]])
        episode = int(fields[columns["episode"]])
        value = float(fields[columns["return"]])
    except ValueError:
        return None
    if not (frame_value.is_integer() and frame_value >= 0 and math.isfinite(value)):
        return None
    return int(frame_value), episode, value


def _parse_success(fields: list[str], columns: dict[str, int]) -> tuple[bool, bool] | None:
    """A row's (success_once, success_at_end), or None where either is absent or not 0/1."""
    flags = []
    for name in ("success_once", "success_at_end"):
        i = columns.get(name)
        text = fields[i].strip() if i is not None and i < len(fields) else ""
        if text not in ("0", "1"):
            return None
        flags.append(text == "1")
    return flags[0], flags[1]


def _check_returns(
    evaluations: tuple[Evaluation, ...],
    bounds: tuple[float, float],
    where: str,
    problems: list[Problem],
) -> None:
    if not evaluations:
        return
    returns = np.concatenate([e.returns for e in evaluations])
    outside = (returns < bounds[0]) | (returns > bounds[1])
    if outside.any():
        problems.append(
            Problem(
                "out of range",
                where,
                f"{int(outside.sum())} episode returns outside [{bounds[0]:g}, {bounds[1]:g}] "
                f"(min {returns.min():g}, max {returns.max():g})",
            )
        )


@dataclass(frozen=True)
class Cell:
    """The per-seed scores of one algorithm on one task at one frame count."""

    algo: str
    task: str
    frame: int
    seeds: tuple[int, ...]
    values: np.ndarray
    missing: tuple[tuple[int, str], ...]
    off_grid: tuple[tuple[int, int], ...]

    @property
    def n(self) -> int:
        """How many seeds have a score."""
        return len(self.seeds)

    @property
    def mean(self) -> float:
        """Mean over seeds of the per-seed scores (nan when there are none)."""
        return float(np.mean(self.values)) if self.n else math.nan

    @property
    def std(self) -> float:
        """Sample standard deviation over seeds (ddof=1; nan with fewer than two seeds)."""
        return float(np.std(self.values, ddof=1)) if self.n >= 2 else math.nan


def cells_at(runs: list[Run], frame: int) -> dict[tuple[str, str], Cell]:
    """Group `runs` by (algo, task) and look each run's score up at `frame`."""
    grouped: dict[tuple[str, str], list[Run]] = {}
    for run in runs:
        grouped.setdefault((run.algo, run.task), []).append(run)
    cells = {}
    for (algo, task), group in grouped.items():
        seeds, values, missing, off_grid = [], [], [], []
        for run in sorted(group, key=lambda r: r.seed):
            found = run.score_at(frame)
            if found.value is None:
                missing.append((run.seed, found.reason))
                continue
            seeds.append(run.seed)
            values.append(found.value)
            if found.eval_frame != frame:
                off_grid.append((run.seed, found.eval_frame))
        cells[algo, task] = Cell(
            algo, task, frame, tuple(seeds), np.array(values), tuple(missing), tuple(off_grid)
        )
    return cells


def score_problems(
    cells: dict[tuple[str, str], Cell], frame: int, runs: list[Run]
) -> list[Problem]:
    """Lines for the runs of `cells` without a score at `frame`, and one line for off-grid use.

    When no run at all has a score at `frame`, one line says so instead of one per cell.
    """
    if not any(c.n for c in cells.values()):
        reached = max((r.frames_reached for r in runs), default=0)
        return [
            Problem(
                "no score",
                f"{frame} frames",
                f"no run has a score at this frame count; the runs reach at most {reached}",
            )
        ]
    problems = []
    for cell in cells.values():
        if not cell.missing:
            continue
        by_reason: dict[str, list[int]] = {}
        for seed, reason in cell.missing:
            by_reason.setdefault(reason, []).append(seed)
        detail = "; ".join(
            f"seed {', '.join(map(str, seeds))}: {reason}" for reason, seeds in by_reason.items()
        )
        problems.append(
            Problem(
                "no score",
                f"{cell.algo} on {cell.task} at {frame} frames",
                f"{len(cell.missing)} of {len(cell.missing) + cell.n} runs left out ({detail})",
            )
        )
    off_grid = [f for c in cells.values() for _, f in c.off_grid]
    if off_grid:
        used = ", ".join(map(str, sorted(set(off_grid))))
        problems.append(
            Problem(
                "off grid",
                f"{frame} frames",
                f"not an evaluation frame of {len(off_grid)} runs: each uses its last evaluation "
                f"less than one interval before it (at {used})",
            )
        )
    return problems


@dataclass(frozen=True)
class FrameChoice:
    """The frame counts a table shows, and what its caption says about why those."""

    frames: list[int]
    note: str = ""


def choose_frames(runs: list[Run]) -> FrameChoice:
    """The frame counts to show when none are asked for: those of the paper's (PAPER_FRAMES)
    at which some run has a score; when there is none, the last evaluation frame that every
    run with an evaluation shares, so that each cell has all its seeds (the note says so)."""
    reached = [f for f in PAPER_FRAMES if any(c.n for c in cells_at(runs, f).values())]
    if reached:
        missed = " and ".join(frame_label(f) for f in PAPER_FRAMES if f not in reached)
        note = f"; the paper also reports {missed}, which no run reaches" if missed else ""
        return FrameChoice(reached, note)
    grids = [{e.frame for e in r.evaluations} for r in runs if r.evaluations]
    if not grids:
        return FrameChoice(list(PAPER_FRAMES))
    paper = " and ".join(frame_label(f) for f in PAPER_FRAMES)
    shared = set.intersection(*grids)
    if shared:
        return FrameChoice(
            [max(shared)], f", the last evaluation every run reached; the paper reports {paper}"
        )
    return FrameChoice(
        [min(max(g) for g in grids)],
        ", the last evaluation of the shortest run (the runs share no evaluation frame); "
        f"the paper reports {paper}",
    )
