"""The Slurm executor: one submitit job array per sweep, preemption-safe.

Each array task trains one run. The submitted callable is a `submitit.helpers.Checkpointable`.
Before a preemption or the time limit Slurm sends USR2 (`--signal=USR2@90`, 90 s ahead).
submitit's own handler would call our `checkpoint()` and requeue the job (`scontrol requeue`,
then exit) right inside the signal handler, wherever the training was interrupted, with nothing
saved since the last evaluation. So `SlurmRun` keeps that handler aside and installs one that
only sets a `harness.loop.StopRequest`: the loop takes it after the agent step in progress,
saves a checkpoint that also keeps the episode in progress, and `train()` returns "stopped";
only then, from the main thread, is submitit's handler called to do what it does (call
`checkpoint()`, count the time-out against `max_timeouts`, requeue, exit). submitit stays the
one owner of the time-out count and the requeue; the requeued job calls `train()` again,
which goes on from that checkpoint exactly, so nothing is trained twice. Should the loop not
reach the end of its step before the kill (an evaluation or a checkpoint of more than 90 s),
the job dies as before and resumes from the last checkpoint. A job requeued from outside
(`scontrol requeue`, a node failure) gets no USR2: it resumes from the checkpoint written
after the last evaluation, so up to one evaluation interval is trained twice.

A job that leaves the queue without finishing its run or recording a failure (`scancel`, a
kill, a lost node) leaves the run `lost`: so says the waiting `harness run`, and `harness
status` (store.RunFolder.record); running `harness run` again resubmits and resumes it.

Logs live in the sweep folder: `DIR/.submitit/<job id>/`, stdout and stderr in one
`<job id>_0_log.out` per task. The job id and log path of every submitted run go to
`DIR/.harness/runs.json` (and, once the job starts, to the run's `job.json`), so `harness
status` can point at them and a rerun of `harness run` waits for runs that are still queued
instead of submitting them again.

Settings, lowest precedence first: the defaults below, `--slurm-config FILE` (JSON or TOML,
top-level keys or a [slurm] table), the command-line options.
"""

from __future__ import annotations

import contextlib
import getpass
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import submitit
from submitit.core.utils import JobPaths, pickle_load

from harness import store
from harness.errors import UserError
from harness.executors.common import Counts, run_spec
from harness.executors.progress import Progress
from harness.runner import Run
from harness.store import now

SETTINGS: dict[str, tuple[type, object, str]] = {
    "partition": (str, None, "partition (queue) to submit to; the cluster's default if unset"),
    "time": (int, 1440, "time limit per job in minutes; a longer run is requeued at it"),
    "cpus": (int, None, "CPUs per run (default: --threads, else 1)"),
    "gpus": (int, None, "GPUs per run (default: 1 with --device cuda, else 0)"),
    "mem": (float, None, "memory per run in GB; the cluster's default if unset"),
    "array_parallelism": (int, 256, "most runs of the array running at once"),
    "account": (str, None, "account to charge"),
    "qos": (str, None, "quality of service"),
    "constraint": (str, None, "node features required (sbatch --constraint)"),
    "exclude": (str, None, "nodes to avoid"),
    "setup": (list, [], "shell lines run before each job, e.g. module load"),
    "additional_parameters": (dict, {}, "any other sbatch option, e.g. {'mail-type': 'END'}"),
    "max_timeouts": (int, 20, "requeues after time-outs per run (preemptions are unlimited)"),
    "poll_seconds": (float, 30.0, "seconds between squeue calls while waiting"),
    "job_name": (str, "harness", "the jobs' name in squeue"),
}
ENDED = {
    "BOOT_FAIL",
    "CANCELLED",
    "COMPLETED",
    "DEADLINE",
    "FAILED",
    "NODE_FAIL",
    "OUT_OF_MEMORY",
    "TIMEOUT",
}
"""Job states after which a job will not run again (PREEMPTED is left out: with
PreemptMode=REQUEUE the job comes back)."""
ARRAY_LIMIT = 1000
"""Tasks per array: Slurm's default MaxArraySize is 1001."""


def load_settings(path: Path | None, cli: dict) -> dict:
    """The defaults, then the config file, then the command-line values that are not None."""
    settings = {key: default for key, (_, default, _) in SETTINGS.items()}
    if path is not None:
        settings |= _read_config(Path(path))
    settings |= {k: v for k, v in cli.items() if v is not None}
    for key in ("time", "array_parallelism", "cpus", "max_timeouts"):
        value = settings[key]
        if value is not None and value < 1:
            raise UserError(f"slurm {key}={value} must be >= 1")
    for key in ("gpus", "mem"):
        if settings[key] is not None and settings[key] < 0:
            raise UserError(f"slurm {key}={settings[key]} must be >= 0")
    if settings["poll_seconds"] <= 0:
        raise UserError(f"slurm poll_seconds={settings['poll_seconds']} must be > 0")
    return settings


def _read_config(path: Path) -> dict:
    try:
        text = path.read_text()
    except OSError as err:
        raise UserError(f"--slurm-config {path}: {err.strerror}") from None
    try:
        if path.suffix == ".toml":
            import tomllib

            data = tomllib.loads(text)
        else:
            data = json.loads(text)
    except ImportError:
        raise UserError(f"--slurm-config {path}: TOML needs Python 3.11; use JSON") from None
    except ValueError as err:
        kind = "TOML" if path.suffix == ".toml" else "JSON"
        raise UserError(f"--slurm-config {path}: not valid {kind} ({err})") from None
    if isinstance(data, dict) and isinstance(data.get("slurm"), dict):
        data = data["slurm"]
    if not isinstance(data, dict):
        raise UserError(f"--slurm-config {path}: expected a table of settings")
    out = {}
    for key, value in data.items():
        if key not in SETTINGS:
            raise UserError(
                f"--slurm-config {path}: unknown setting {key!r}; valid settings: "
                + ", ".join(SETTINGS)
            )
        kind = SETTINGS[key][0]
        ok = isinstance(value, kind) or (kind is float and isinstance(value, int))
        if kind in (int, float) and isinstance(value, bool):
            ok = False
        if value is not None and not ok:
            raise UserError(f"--slurm-config {path}: {key}={value!r} should be a {kind.__name__}")
        out[key] = value
    return out


class SlurmRun(submitit.helpers.Checkpointable):
    """The callable each array task runs: train one run (resuming it if it has a checkpoint)."""

    def __init__(self, train_kwargs: dict) -> None:
        self.train_kwargs = train_kwargs

    def __call__(self, spec: dict) -> str:
        from harness.loop import StopRequest  # torch: only where a run trains

        env = submitit.JobEnvironment()
        restart = int(os.environ.get("SLURM_RESTART_COUNT", "0"))
        log = env.paths.stdout
        print(f"=== {now()}: {spec['path']} (job {env.job_id}, restart {restart})", flush=True)
        # submitit's handler of the preemption signal requeues the job from inside the handler;
        # ours asks the loop to stop at its next step, and submitit's runs after the save.
        signum = getattr(signal, f"SIG{env.USR_SIG}")
        requeue = signal.getsignal(signum)
        stop = StopRequest()
        signal.signal(signum, lambda *_: stop.set())
        outcome, error = run_spec(
            spec,
            executor="slurm",
            log=str(log),
            job_id=env.job_id,
            restart=restart,
            stop=stop,
            **self.train_kwargs,
        )
        if outcome == "stopped":
            saved = store.RunFolder(spec["path"]).status().get("frames_done")
            print(
                f"=== {now()}: SIG{env.USR_SIG} at frame {stop.frame}; checkpoint at frame {saved}",
                flush=True,
            )
            if not callable(requeue):
                raise RuntimeError(f"no submitit handler of SIG{env.USR_SIG} to requeue the job")
            requeue(signum, None)  # checkpoint() below, then `scontrol requeue` and exit
        print(f"=== {now()}: {outcome}", flush=True)
        if outcome == "failed":
            raise RuntimeError(f"{spec['path']}: {error}")  # the job ends FAILED in Slurm
        return outcome

    def checkpoint(self, spec: dict) -> submitit.helpers.DelayedSubmission:
        # Called by submitit's handler on preemption or time-out, after the loop saved its
        # checkpoint.pt: the resubmission is the same call, and train() resumes from there.
        print(f"=== {now()}: preempted or timed out; requeueing {spec['path']}", flush=True)
        return submitit.helpers.DelayedSubmission(self, spec)


def active_jobs() -> dict[str, str]:
    """{job id: state} of this user's queued, running or requeued jobs (array tasks one by one)."""
    out = subprocess.run(
        ["squeue", "-h", "-r", "-u", getpass.getuser(), "-o", "%i|%T"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    if out.returncode != 0:
        raise RuntimeError(f"squeue failed: {out.stderr.strip() or out.returncode}")
    jobs = {}
    for line in out.stdout.splitlines():
        job_id, _, state = line.strip().partition("|")
        if job_id and state not in ENDED:
            jobs[job_id] = state
    return jobs


def run_slurm(
    runs: list[Run],
    out: Path,
    settings: dict,
    *,
    wait: bool,
    device: str,
    threads: int,
    tensorboard: bool,
    progress: Progress | None = None,
) -> tuple[Counts, int]:
    """Submits the unfinished runs (one job array); waits for them unless `wait` is False,
    showing the `progress` of the running ones (none when None).

    Returns the counts and how many runs are still queued or running (0 after waiting)."""
    if shutil.which("sbatch") is None or shutil.which("squeue") is None:
        raise UserError(
            "--executor slurm: no Slurm commands (sbatch, squeue) on this machine; "
            "valid executors here: inline, local"
        )
    try:
        queued = active_jobs()
    except RuntimeError as err:
        raise UserError(f"--executor slurm: {err}") from None
    counts = Counts()
    manifest = store.read_manifest(out)
    todo: list[Run] = []
    waiting: dict[Path, tuple[Run, str, str | None]] = {}
    for run in runs:
        if store.RunFolder(run.path).is_done():
            counts.add("done", run)
            continue
        entry = store.manifest_entry(out, run.path, manifest)
        if entry.get("job_id") in queued:
            waiting[run.path] = (run, entry["job_id"], entry.get("log"))
        else:
            todo.append(run)
    if waiting:
        print(f"{len(waiting)} runs are already queued or running on Slurm: not submitted again")
    if todo:
        jobs = _submit(todo, out, settings, device, threads, tensorboard)
        extra = {}
        for run, job in zip(todo, jobs):
            waiting[run.path] = (run, job.job_id, str(job.paths.stdout))
            extra[str(run.path)] = {
                "executor": "slurm",
                "job_id": job.job_id,
                "log": str(job.paths.stdout),
                "submitted": now(),
            }
        store.update_manifest(out, {Path(p): fields for p, fields in extra.items()})
        ids = sorted({job.job_id.split("_")[0] for job in jobs}, key=int)
        print(
            f"submitted {len(todo)} runs to Slurm as job {', '.join(ids)} "
            f"(logs in {Path(out) / '.submitit'})",
            flush=True,
        )
    if not wait or not waiting:
        return counts, len(waiting)
    print(f"waiting for {len(waiting)} runs (Ctrl-C stops waiting, not the jobs)", flush=True)
    _wait(waiting, out, settings["poll_seconds"], counts, progress)
    return counts, 0


def _submit(todo, out, settings, device, threads, tensorboard) -> list:
    cpus = settings["cpus"] or max(threads, 1)
    gpus = settings["gpus"] if settings["gpus"] is not None else int(device == "cuda")
    executor = submitit.AutoExecutor(
        folder=Path(out).resolve() / ".submitit" / "%j",
        cluster="slurm",
        slurm_max_num_timeout=settings["max_timeouts"],
    )
    params = {
        "name": settings["job_name"],
        "timeout_min": settings["time"],
        "cpus_per_task": cpus,
        "slurm_array_parallelism": settings["array_parallelism"],
        "slurm_stderr_to_stdout": True,  # tracebacks next to the lines before them
    }
    if gpus:
        params["gpus_per_node"] = gpus
    if settings["mem"]:
        params["mem_gb"] = settings["mem"]
    for key in ("partition", "account", "qos", "constraint", "exclude", "setup"):
        if settings[key]:
            params[f"slurm_{key}"] = settings[key]
    if settings["additional_parameters"]:
        params["slurm_additional_parameters"] = settings["additional_parameters"]
    executor.update_parameters(**params)
    job = SlurmRun({"device": device, "threads": threads or cpus, "tensorboard": tensorboard})
    jobs = []
    said = io.StringIO()  # submitit prints sbatch's complaints; they go into our one line
    try:
        with contextlib.redirect_stderr(said):
            for start in range(0, len(todo), ARRAY_LIMIT):
                chunk = todo[start : start + ARRAY_LIMIT]
                jobs += executor.map_array(job, [run.spec() for run in chunk])
        sys.stderr.write(said.getvalue())
    except (subprocess.CalledProcessError, submitit.core.utils.FailedJobError) as err:
        output = getattr(err, "stderr", None) or getattr(err, "output", None) or err
        if isinstance(output, bytes):
            output = output.decode(errors="replace")
        raise UserError(f"sbatch refused the jobs: {' '.join(str(output).split())}") from None
    return jobs


def _wait(
    waiting: dict, out: Path, poll: float, counts: Counts, progress: Progress | None = None
) -> None:
    progress = progress or Progress(enabled=False)
    seen: dict[str, str] = {}

    def running() -> list[Path]:
        return [path for path, (_, job_id, _) in waiting.items() if seen.get(job_id) == "RUNNING"]

    failures_in_a_row = 0
    try:
        while waiting:
            # squeue every `poll` seconds; the running runs' progress as often as it is due
            deadline = time.monotonic() + poll
            while (left := deadline - time.monotonic()) > 0:
                time.sleep(min(left, progress.tick))
                progress.show(running())
            try:
                queued = active_jobs()
                failures_in_a_row = 0
            except (RuntimeError, subprocess.TimeoutExpired) as err:
                failures_in_a_row += 1
                if failures_in_a_row in (1, 10, 100):
                    progress.close()
                    print(f"warning: {err}; still waiting", file=sys.stderr, flush=True)
                continue
            for path, (run, job_id, log) in list(waiting.items()):
                state = queued.get(job_id)
                if state:
                    if state != seen.get(job_id):
                        progress.say(f"job {job_id} {state.lower()}: {run.label}")
                        seen[job_id] = state
                    continue
                del waiting[path]
                outcome, error = _finish(run, job_id, log, out)
                counts.add(outcome, run, error, log)
                text = f": {error}" if error else ""
                progress.say(f"{outcome}: {run.label} (job {job_id}){text}")
        progress.close()
    except KeyboardInterrupt:
        progress.close()
        print(
            f"stopped waiting; {len(waiting)} runs stay queued or running on Slurm. "
            f"Follow them with: harness status {out}",
            file=sys.stderr,
        )
        raise


def _finish(run: Run, job_id: str, log: str | None, out: Path) -> tuple[str, str | None]:
    """The outcome of a run whose job has left the queue: done, failed (recorded by the run,
    or by submitit's result, which this records), busy, or lost (nothing said why)."""
    folder = store.RunFolder(run.path)
    status = folder.status()
    if folder.is_done():
        return "done", None
    if status.get("state") == "failed":
        return "failed", status.get("error") or "failed"
    job = folder.job()
    mine = [a for a in job.get("attempts", []) if a.get("job_id") == job_id]
    if mine and mine[-1].get("outcome") == "busy":
        return "busy", None
    paths = JobPaths(Path(out).resolve() / ".submitit" / "%j", job_id=job_id)
    if not paths.result_pickle.exists():  # killed, cancelled or its node lost
        record = folder.record({"executor": "slurm", "job_id": job_id}, known_jobs=())
        if record.state == "lost":
            return "lost", record.error
    error = f"Slurm job {job_id} ended without finishing the run"
    try:
        kind, result = pickle_load(paths.result_pickle)
        if kind == "error":  # e.g. submitit's "timed-out too many times"
            error += f" ({str(result).strip().splitlines()[-1]})"
    except Exception:  # missing, half-written or foreign: the log says more
        pass
    folder.mark_failed(error, log)
    return "failed", error
