"""The `harness` command line."""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

from harness.aggregate.cli import register as register_aggregate
from harness.errors import UserError, WriteError, check_folder


def _csv(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line and exit code 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="harness", description="Train and compare multi-view visual RL agents.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    run = sub.add_parser(
        "run", help="train algorithms x tasks x sweeps x seeds; skips finished runs, resumes others"
    )
    run.add_argument("--algo", type=_csv, help="algorithm(s), comma separated")
    run.add_argument(
        "--task", type=_csv, help="task id(s), comma separated, e.g. dmc/cartpole-swingup"
    )
    run.add_argument("--suite", type=_csv, help="task suite(s): the paper's tasks of that suite")
    run.add_argument(
        "--study",
        help="a named sweep: validation (does each algorithm learn; cpu preset, 2 seeds, local) or "
        "one of the paper's experiments: table2, fig5a, fig5b, fig5c, fig6d, fig6e, fig5, fig6, "
        "ablations (--algo/--task/--suite then narrow it down)",
    )
    run.add_argument(
        "--seeds",
        type=int,
        help="number of seeds, 0..N-1 (default 1; a study's own 5 with --study)",
    )
    run.add_argument("--preset", help="paper (default, or the study's), cpu or debug")
    run.add_argument(
        "--frames", type=int, help="training budget in environment frames (default: the preset's)"
    )
    run.add_argument(
        "--extend",
        action="store_true",
        help="continue stored runs whose only difference is a smaller --frames budget to the "
        "new one, from their last checkpoint (recorded in config.json under 'extensions')",
    )
    run.add_argument(
        "--restart",
        action="store_true",
        help="train from frame 0 the runs whose eval.csv/train.csv have no checkpoint to resume "
        "from, moving their files aside to <run>/.restart-<time>/ (never deleted)",
    )
    run.add_argument(
        "--out", type=Path, default=Path("results"), help="results folder (default results)"
    )
    run.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config key (repeatable); see `harness list`",
    )
    run.add_argument(
        "--sweep",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="a sweep axis (repeatable; axes multiply): one run per value, in its own folder "
        "DIR/<algo>@KEY=V/...",
    )
    run.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    run.add_argument(
        "--threads",
        type=int,
        default=0,
        help="torch CPU threads per run (0: torch's default inline; cores / workers under "
        "local; --cpus under slurm)",
    )
    run.add_argument(
        "--tensorboard", action="store_true", help="also write TensorBoard logs in each run folder"
    )
    run.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress lines (one per running run: frames, frames/s, last return, time left)",
    )
    run.add_argument(
        "--progress-every",
        type=float,
        default=30.0,
        metavar="SECONDS",
        help="when the output is not a terminal: print the progress lines every SECONDS "
        "(default 30); on a terminal they are redrawn in place",
    )
    run.add_argument(
        "--executor",
        choices=("inline", "local", "slurm"),
        help="inline (default, or the study's): one after another in this process; local: in parallel on this "
        "machine; slurm: a submitit job array",
    )
    run.add_argument(
        "--workers",
        type=int,
        help="local: most runs at once (default: CPU cores // --threads, or the cores when "
        "--threads is 0, each run then getting 1 thread)",
    )
    slurm = run.add_argument_group("slurm executor (defaults from --slurm-config, then these)")
    slurm.add_argument("--slurm-config", type=Path, help="JSON or TOML file of cluster defaults")
    slurm.add_argument("--partition", help="partition (default: the cluster's)")
    slurm.add_argument("--time", type=int, help="time limit per job in minutes (default 1440)")
    slurm.add_argument("--cpus", type=int, help="CPUs per run (default: --threads, else 1)")
    slurm.add_argument(
        "--gpus", type=int, help="GPUs per run (default: 1 with --device cuda, else 0)"
    )
    slurm.add_argument("--mem", type=float, help="memory per run in GB (default: the cluster's)")
    slurm.add_argument(
        "--array-parallelism", type=int, help="most array tasks running at once (default 256)"
    )
    slurm.add_argument(
        "--no-wait",
        action="store_true",
        help="submit and return; follow the runs with `harness status DIR`",
    )
    run.set_defaults(func=cmd_run)

    status = sub.add_parser("status", help="one line per run under DIR and a summary")
    status.add_argument("dir", type=Path, help="a results (sweep) folder")
    status.add_argument(
        "--watch",
        type=float,
        nargs="?",
        const=10.0,
        metavar="SECONDS",
        help="refresh every SECONDS (default 10) until every run is done or failed",
    )
    status.set_defaults(func=cmd_status)

    lst = sub.add_parser(
        "list", help="algorithms, tasks, presets and every config key with its default"
    )
    lst.add_argument("--algo", type=_csv, help="only these algorithms")
    lst.set_defaults(func=cmd_list)

    register_aggregate(sub)
    return parser


def _study_defaults(args: argparse.Namespace) -> None:
    """Fills --preset, --frames and --executor from the study where the command leaves them."""
    from harness.studies import STUDIES

    study = STUDIES.get(args.study) if args.study else None
    for name, fallback in (("preset", "paper"), ("frames", None), ("executor", "inline")):
        if getattr(args, name) is None:
            setattr(args, name, getattr(study, name, None) or fallback)


def cmd_run(args: argparse.Namespace) -> int:
    from harness.config import parse_overrides
    from harness.executors.common import summary_line
    from harness.executors.progress import Progress
    from harness.runner import (
        describe,
        expand,
        extend_budgets,
        parse_sweeps,
        record_expansion,
        restart_runs,
    )

    _study_defaults(args)
    settings = None
    if args.executor == "slurm":
        from harness.executors.slurm import load_settings

        settings = load_settings(
            args.slurm_config,
            {
                "partition": args.partition,
                "time": args.time,
                "cpus": args.cpus,
                "gpus": args.gpus,
                "mem": args.mem,
                "array_parallelism": args.array_parallelism,
            },
        )
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers {args.workers}: need at least 1")
    if args.threads < 0:
        raise UserError(f"--threads {args.threads}: need 0 (torch's default) or more")
    if not args.progress_every > 0:
        raise UserError(f"--progress-every {args.progress_every:g}: need a number of seconds > 0")
    check_folder("--out", args.out)
    runs = expand(
        args.algo,
        args.task,
        args.suite,
        args.seeds,
        args.preset,
        args.out,
        args.frames,
        parse_overrides(args.overrides),
        sweep=parse_sweeps(args.sweep),
        study=args.study,
        extend=args.extend,
        restart=args.restart,
    )
    if args.executor != "slurm":  # a Slurm job checks the device of the node it runs on
        from harness.loop import check_compute, resolve_device

        device = resolve_device(args.device)
        for run in runs:
            check_compute(run.config, device)
    # The first write into --out: an unwritable place stops the command here, in one line.
    record_expansion(args.out, runs)
    if args.extend:
        extended = extend_budgets(runs)
        print(f"--extend: {len(extended)} runs continue to a larger budget", flush=True)
    if args.restart:
        restart_runs(runs)
    print(describe(runs), flush=True)
    train_kwargs = {"device": args.device, "tensorboard": args.tensorboard}
    shown = {"enabled": not args.no_progress, "every": args.progress_every}
    extra = ""
    if args.executor == "inline":
        from harness.executors.inline import run_inline

        counts = run_inline(
            runs, Progress(sys.stderr, **shown), threads=args.threads, **train_kwargs
        )
    elif args.executor == "local":
        from harness.executors.local import default_workers, run_local, threads_per_run

        workers = args.workers or default_workers(args.threads)
        threads = threads_per_run(args.threads, workers)
        print(f"local executor: at most {workers} runs at once, {threads} threads each")
        counts = run_local(
            runs, workers, Progress(sys.stdout, **shown), threads=threads, **train_kwargs
        )
    else:
        from harness.executors.slurm import run_slurm

        counts, queued = run_slurm(
            runs,
            args.out,
            settings,
            wait=not args.no_wait,
            threads=args.threads,
            # the run folders are on a shared file system: read them less often
            progress=Progress(sys.stdout, refresh=5.0, **shown),
            **train_kwargs,
        )
        if queued:
            extra = f", {queued} queued on Slurm (follow them: harness status {args.out})"
    for path, error, log in counts.failures:
        print(f"failed: {path}: {error}" + (f" (log: {log})" if log else ""))
    curves = sorted({str(run.path.parent.parent) for run in runs})
    print("evaluation curves (eval.csv per seed) in: " + ", ".join(curves))
    print(summary_line(counts, len(runs), extra))
    return 1 if counts.failed or counts.lost else 0


def cmd_status(args: argparse.Namespace) -> int:
    from harness.status import show

    return show(args.dir, args.watch)


def cmd_list(args: argparse.Namespace) -> int:
    from algorithms import ALGORITHMS
    from harness.config import PRESET_NAMES, TRAIN_PRESETS, TrainConfig, check_names, field_docs
    from tasks import SUITES, TASKS

    algos = args.algo or list(ALGORITHMS)
    check_names(algos, "paper")
    print("algorithms: " + ", ".join(ALGORITHMS))
    print("presets: " + ", ".join(PRESET_NAMES))
    print("suites: " + ", ".join(f"{name} ({len(ids)} tasks)" for name, ids in SUITES.items()))
    print("tasks:")
    for spec in TASKS.values():
        note = "" if spec.in_paper else "  (validation, not in the paper)"
        cameras = ",".join(map(str, spec.cameras))
        print(f"  {spec.id:28s} action_repeat={spec.action_repeat} cameras={cameras}{note}")

    def show(cls, presets: dict[str, dict]) -> None:
        docs = field_docs(cls)
        for f in dataclasses.fields(cls):
            values = ", ".join(
                f"{p}={presets[p][f.name]}" for p in PRESET_NAMES if f.name in presets.get(p, {})
            )
            extra = f"  [{values}]" if values else ""
            print(f"    {f.name} = {f.default!r}{extra}")
            if f.name in docs:
                print(f"        {docs[f.name]}")

    print("loop config keys (all algorithms):")
    show(TrainConfig, TRAIN_PRESETS)

    def settings(values: dict) -> str:
        return ", ".join(f"{k}={v!r}" for k, v in values.items())

    for name in algos:
        entry = ALGORITHMS[name]
        print(f"{name} config keys:")
        show(entry.config, entry.presets)
        if entry.readings:
            print(f"{name} readings of the method (--set reading=NAME; each beside the defaults):")
            for reading, values in entry.readings.items():
                print(f"    {reading:28s} {settings(values) or '(the defaults)'}")
        if entry.task_overrides:
            print(f"{name} per-task settings (every preset):")
            for task, values in entry.task_overrides.items():
                print(f"    {task:28s} {settings(values)}")
        for preset, tasks in entry.preset_task_overrides.items():
            print(
                f"{name} per-task settings under {preset} (above those; action_repeat=0: the task's):"
            )
            for task, values in tasks.items():
                print(f"    {task:28s} {settings(values)}")
    return 0


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (UserError, WriteError) as err:  # WriteError: a results or output folder's write
        print(f"harness: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("harness: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
