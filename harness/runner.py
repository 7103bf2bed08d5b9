"""Expanding algorithms x tasks x sweep points x seeds into runs, and running them inline.

Every run is resolved and every folder checked before anything starts. A sweep point (from
`--sweep key=v1,v2` or a `--study`) is a set of config overrides; its runs carry the label
`variant = "k=v[,k2=v2]"` (sorted keys) and live in `DIR/<algo>@<variant>/...`. A point whose
resolved config equals the plain one (e.g. T=10 when 10 is the default) is the plain run: it
gets no label and shares the plain folder, so a study never trains the same config twice.
Training the runs is the executors' part (harness/executors/).
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
from dataclasses import dataclass
from pathlib import Path

from harness import store
from harness.config import ResolvedConfig, check_names, check_tasks, resolve
from harness.errors import UserError


@dataclass(frozen=True)
class Run:
    config: ResolvedConfig
    path: Path

    @property
    def label(self) -> str:
        algo = (
            f"{self.config.algo}@{self.config.variant}" if self.config.variant else self.config.algo
        )
        return f"{algo} {self.config.task} seed {self.config.seed}"

    def spec(self) -> dict:
        """What another process needs to rebuild this run (see `from_spec`)."""
        cfg = self.config
        return {
            "algo": cfg.algo,
            "task": cfg.task,
            "seed": cfg.seed,
            "preset": cfg.preset,
            "frames": cfg.train.frames,
            "overrides": {k: value_text(v) for k, v in cfg.overrides.items()},
            "variant": cfg.variant,
            "path": str(Path(self.path).resolve()),
            "config": cfg.to_dict(),
        }

    @staticmethod
    def from_spec(spec: dict) -> Run:
        cfg = resolve(
            spec["algo"],
            spec["task"],
            spec["seed"],
            spec["preset"],
            spec["frames"],
            spec["overrides"],
        )
        cfg = dataclasses.replace(cfg, variant=spec["variant"])
        # Compared as JSON holds them (tuples as lists): the local executor's spec came as JSON.
        if json.loads(json.dumps(cfg.to_dict())) != json.loads(json.dumps(spec["config"])):
            diffs = store.config_differences(spec["config"], cfg.to_dict())
            raise RuntimeError(
                f"the run's config resolves differently here than where it was submitted "
                f"({'; '.join(diffs[:3]) or 'variant'}): has the code changed since?"
            )
        return Run(cfg, Path(spec["path"]))


def value_text(value) -> str:
    """A parsed config value written back as `--set` text (it parses to the same value)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, tuple):
        return ",".join(value_text(v) for v in value)
    return str(value)


def parse_sweeps(pairs: list[str]) -> dict[str, list[str]]:
    """`--sweep key=v1,v2,...` (repeatable) as {key: [v1, v2, ...]}, in the order given."""
    axes: dict[str, list[str]] = {}
    for pair in pairs:
        key, sep, values = pair.partition("=")
        key = key.strip()
        items = list(dict.fromkeys(v.strip() for v in values.split(",") if v.strip()))
        if not sep or not key or not items:
            raise UserError(f"--sweep {pair!r}: expected key=value1,value2,...")
        if key in axes:
            raise UserError(f"--sweep {key} is given twice; give its values once, comma separated")
        axes[key] = items
    return axes


def _points(study_points: tuple[dict, ...], sweep: dict[str, list[str]], where: str) -> list[dict]:
    """The product of a study's points and the --sweep axes, as text overrides."""
    sweep_points = [dict(zip(sweep, combo)) for combo in itertools.product(*sweep.values())]
    points = []
    for base in study_points:
        for extra in sweep_points:
            clash = sorted(set(base) & set(extra))
            if clash:
                raise UserError(f"--sweep {clash[0]}: {where} already varies {clash[0]}")
            points.append({k: value_text(v) for k, v in base.items()} | extra)
    return points


def _study(name: str, algos, tasks, suites) -> tuple[list[str], list[str], tuple[dict, ...], int]:
    from algorithms import ALGORITHMS
    from harness.studies import STUDIES
    from tasks import SUITES

    if name not in STUDIES:
        raise UserError(f"unknown study {name!r}; valid studies: {', '.join(STUDIES)}")
    study = STUDIES[name]
    study_algos = list(study.algos or ALGORITHMS)
    missing = [a for a in study_algos if a not in ALGORITHMS]
    if missing:
        raise UserError(
            f"--study {name} needs algorithm {', '.join(map(repr, missing))}, which this harness "
            f"does not have yet; algorithms here: {', '.join(ALGORITHMS)}"
        )
    study_tasks = list(study.tasks or [t for ids in SUITES.values() for t in ids])
    if algos:
        check_names(algos, "paper")
        outside = [a for a in algos if a not in study_algos]
        if outside:
            raise UserError(
                f"--algo {outside[0]} is not in study {name}; its algorithms: {', '.join(study_algos)}"
            )
        study_algos = [a for a in study_algos if a in algos]
    if tasks or suites:
        chosen = check_tasks(tasks, suites)
        outside = [t for t in chosen if t not in study_tasks]
        if outside:
            raise UserError(
                f"task {outside[0]} is not in study {name}; its tasks: {', '.join(study_tasks)}"
            )
        study_tasks = [t for t in study_tasks if t in chosen]
    return study_algos, study_tasks, study.points, study.seeds


def expand(
    algos: list[str] | None,
    tasks: list[str] | None,
    suites: list[str] | None,
    seeds: int | None,
    preset: str,
    out: Path,
    frames: int | None = None,
    overrides: dict[str, str] | None = None,
    *,
    sweep: dict[str, list[str]] | None = None,
    study: str | None = None,
    extend: bool = False,
    restart: bool = False,
) -> list[Run]:
    """Every (algorithm, task, point, seed) run, resolved and checked before any of them starts.

    With `study`, its grid, restricted to `algos` and `tasks`/`suites` where those are given;
    `seeds` (when given) replaces the study's seed count. With `extend`, a stored run whose
    config differs only by a smaller `train.frames` passes the check (see `extend_budgets`).
    A run with curves but no checkpoint stops the command unless `restart` (then
    `restart_runs` moves its files aside)."""
    overrides = dict(overrides or {})
    sweep = dict(sweep or {})
    if study:
        algos, task_ids, study_points, study_seeds = _study(study, algos, tasks, suites)
        seeds = study_seeds if seeds is None else seeds
        where = f"study {study}"
    else:
        if not algos:
            from algorithms import ALGORITHMS

            raise UserError(
                f"no algorithm given; use --algo with one of: {', '.join(ALGORITHMS)}, "
                "or --study NAME"
            )
        check_names(algos, preset)
        task_ids = check_tasks(tasks, suites)
        study_points, where = ({},), "the sweep"
        seeds = 1 if seeds is None else seeds
    check_names(algos, preset)
    if seeds < 1:
        raise UserError(f"--seeds {seeds}: need at least 1 seed")
    points = _points(study_points, sweep, where)
    for point in points:
        clash = sorted(set(point) & set(overrides))
        if clash:
            raise UserError(f"--set {clash[0]}: {where} varies {clash[0]} itself; drop the --set")

    runs: dict[Path, Run] = {}
    for algo in algos:
        for task in task_ids:
            plain = resolve(algo, task, 0, preset, frames, overrides)
            for point in points:
                label = ",".join(f"{k}={point[k]}" for k in sorted(point))
                try:
                    cfg = resolve(algo, task, 0, preset, frames, overrides | point)
                except UserError as err:
                    raise UserError(f"sweep point {label}: {err}") from None
                same = (cfg.agent, cfg.train) == (plain.agent, plain.train)
                variant = (
                    ""
                    if same
                    else ",".join(f"{k}={value_text(cfg.overrides[k])}" for k in sorted(point))
                )
                for seed in range(seeds):
                    cfg = resolve(
                        algo, task, seed, preset, frames, overrides | ({} if same else point)
                    )
                    cfg = dataclasses.replace(cfg, variant=variant)
                    path = store.run_dir(out, algo, task, seed, variant)
                    if path in runs:
                        continue
                    store.check_compatible(path, cfg.to_dict(), extend, cfg.sections)
                    if not restart:
                        store.RunFolder(path).check_resumable(cfg.train.frames)
                    runs[path] = Run(cfg, path)
    return list(runs.values())


def extend_budgets(runs: list[Run]) -> list[Run]:
    """Raises each stored run's budget to its resolved one (`expand(..., extend=True)` has
    checked that the budget is all that differs); returns the runs it extended. Every run to
    extend is locked first, so a run being trained elsewhere stops the command before any
    config.json is touched."""
    todo = []
    for run in runs:
        saved = store.read_json(run.path / "config.json")
        if saved and saved.get("train", {}).get("frames", 0) < run.config.train.frames:
            todo.append(run)
    with _locked(todo, "--extend"):
        for run in todo:
            store.extend_budget(run.path, run.config.to_dict(), run.config.sections)
    return todo


@contextlib.contextmanager
def _locked(runs: list[Run], flag: str):
    """Holds every run's lock, or stops the command before anything changes if another
    process trains one of them."""
    with contextlib.ExitStack() as held:
        for run in runs:
            try:
                held.enter_context(store.RunLock(run.path))
            except store.RunBusy:
                raise UserError(
                    f"{flag}: {run.path} is being trained by another process; "
                    "try again once that process has stopped"
                ) from None
        yield


# -- what a command finds in its results folder


def run_state(run: Run) -> str:
    """done | resume (a checkpoint to continue from) | new."""
    folder = store.RunFolder(run.path)
    if folder.is_done():
        return "done"
    return "resume" if folder.has_checkpoint() else "new"


def describe(runs: list[Run]) -> str:
    states = [run_state(r) for r in runs]
    parts = [f"{states.count(s)} {word}" for s, word in _STATE_WORDS if states.count(s)]
    return f"{len(runs)} runs: " + ", ".join(parts)


_STATE_WORDS = (("done", "done (skipped)"), ("resume", "to resume"), ("new", "new"))


def restart_runs(runs: list[Run]) -> list[Run]:
    """`--restart`: moves aside the files of each run whose curves have no checkpoint to
    resume from (`RunFolder.move_aside`), so that it trains from frame 0; returns those runs.
    Every such run is locked first, so a run trained elsewhere stops the command before
    anything moves."""
    todo = [r for r in runs if store.RunFolder(r.path).needs_restart(r.config.train.frames)]
    with _locked(todo, "--restart"):
        for run in todo:
            aside = store.RunFolder(run.path).move_aside()
            print(f"--restart: moved the earlier files of {run.path} to {aside}", flush=True)
    return todo


def record_expansion(out: Path, runs: list[Run]) -> None:
    """Adds `runs` to the results folder's manifest, so that `harness status` lists the ones
    that have not started."""
    store.update_manifest(
        out,
        {
            run.path: {
                "algo": run.config.algo,
                "task": run.config.task,
                "seed": run.config.seed,
                "variant": run.config.variant,
                "frames_total": run.config.train.frames,
            }
            for run in runs
        },
    )
