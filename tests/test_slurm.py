"""`harness run --executor slurm` against a real one-node Slurm cluster started by the test
(tests/slurm_cluster.py): a small sweep as a submitit job array, one job requeued from
outside mid-run (`scontrol requeue`: it resumes from the checkpoint of the last evaluation),
one preempted through submitit's signal (USR2: the loop saves a checkpoint at its next agent
step, then submitit's handler requeues the job); every run finishes with each evaluation row
exactly once and the returns of the same runs trained inline without interruption. A job
killed outright leaves its run `lost`, for the waiting `harness run` and `harness status`."""

import csv
import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import ROOT
from slurm_cluster import SlurmCluster

TASK = "dmc/cartpole-swingup"
FRAMES = 3000
RUN = ["run", "--algo", "drq", "--task", TASK, "--preset", "debug", "--frames", str(FRAMES)]
RUN += ["--threads", "1"]


@pytest.fixture(scope="module")
def cluster():
    with SlurmCluster(kill_wait=2) as c:
        yield c


def _json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return {}


def _eval_frames(run: Path) -> list[tuple[int, int]]:
    with open(run / "eval.csv") as f:
        return [(int(r["frame"]), int(r["episode"])) for r in csv.DictReader(f)]


def _curves(run: Path) -> tuple[list[dict], list[dict]]:
    """eval.csv, and train.csv without its wall-clock column."""
    with open(run / "eval.csv") as f:
        evals = list(csv.DictReader(f))
    with open(run / "train.csv") as f:
        trains = [{k: v for k, v in r.items() if k != "fps"} for r in csv.DictReader(f)]
    return evals, trains


def _harness(*args: str) -> list[str]:
    return [sys.executable, "-m", "harness.cli", *args]


def test_slurm_sweep_survives_requeue_and_preemption(cluster, tmp_path):
    out = tmp_path / "sweep"
    settings = tmp_path / "cluster.json"
    settings.write_text(json.dumps({"partition": cluster.partition, "time": 20, "poll_seconds": 1}))
    env = os.environ | cluster.env | {"MUJOCO_GL": "egl", "PYTHONUNBUFFERED": "1"}
    # The same runs trained inline without interruption, alongside: the reference curves.
    inline = tmp_path / "inline"
    reference = subprocess.Popen(
        _harness(*RUN, "--seeds", "2", "--no-progress", "--out", str(inline)),
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    # The harness waits for its jobs; the test requeues and preempts them meanwhile.
    proc = subprocess.Popen(
        _harness(*RUN, "--seeds", "2", "--executor", "slurm", "--slurm-config", str(settings))
        + ["--cpus", "1", "--out", str(out)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    runs = [out / "drq" / "dmc" / "cartpole-swingup" / f"seed_{k}" for k in (0, 1)]
    interrupted: dict[Path, str] = {}
    deadline = time.monotonic() + 300
    try:
        while proc.poll() is None:
            assert time.monotonic() < deadline, "the sweep did not finish in time"
            for run in runs:
                job = _json(run / "job.json")
                frames = _json(run / "status.json").get("frames_done") or 0
                if run not in interrupted and job.get("job_id") and 1000 <= frames < FRAMES:
                    # Just after the checkpoint at frame 1000: in the next training episode.
                    if run == runs[0]:
                        cluster.run("scontrol", "requeue", job["job_id"])
                    else:  # what Slurm sends ahead of a preemption or the time limit
                        cluster.run("scancel", "--signal=USR2", job["job_id"])
                    interrupted[run] = job["job_id"]
            for job_id in interrupted.values():
                # A requeued job waits ~3 min for its BeginTime; release it at once.
                state = cluster.run("squeue", "-h", "-j", job_id, "-o", "%T|%r", check=False)
                if state.stdout.strip() == "PENDING|BeginTime":
                    cluster.run("scontrol", "update", f"JobId={job_id}", "StartTime=now")
            time.sleep(0.5)
        output = proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
        try:
            reference.wait(timeout=300)
        finally:
            if reference.poll() is None:
                reference.kill()
    assert reference.returncode == 0, reference.stderr.read()
    assert proc.returncode == 0, output + cluster.log_tail()
    assert output.strip().splitlines()[-1] == "2 of 2 runs done, 0 failed", output
    assert len(interrupted) == 2, output
    expected = [(f, 0) for f in range(0, FRAMES + 1, 1000)]
    for run in runs:
        assert _eval_frames(run) == expected  # every evaluation exactly once
        assert _json(run / "status.json")["state"] == "done"
        job = _json(run / "job.json")
        first, *_, last = job["attempts"]
        assert first.get("outcome") != "done" and first["restart"] == 0
        assert last["outcome"] == "done" and last["restart"] >= 1
        assert last["resumed_from_frame"] >= 1000  # resumed from its checkpoint
        assert last["job_id"] == interrupted[run]  # the same job, requeued
        log = Path(job["log"])
        assert log.is_relative_to(out / ".submitit") and log.exists()
        # Interrupted or not, the same returns and training curve as the inline run.
        assert _curves(run) == _curves(inline / run.relative_to(out)), run
    # The preempted run saved at the signal, not at its last evaluation (frame 1000): within
    # an agent step or two (8 frames each) of the frame the signal came at, mid-episode.
    preempted = _json(runs[1] / "job.json")
    log = Path(preempted["log"]).read_text()
    came, saved = map(
        int, re.search(r"SIGUSR2 at frame (\d+); checkpoint at frame (\d+)", log).groups()
    )
    assert 1000 <= came <= saved <= came + 2 * 8 and saved % 1000, log
    assert preempted["attempts"][-1]["resumed_from_frame"] == saved
    assert "preempted or timed out; requeueing" in log  # our checkpoint(), by submitit
    # stderr joins stdout in the one log: slurmstepd's word on the requeue is on stderr.
    assert "CANCELLED AT" in log and "DUE TO JOB REQUEUE" in log, log
    assert not list((out / ".submitit").rglob("*.err"))

    # The same command again: everything is done, nothing is submitted.
    again = subprocess.run(
        proc.args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120
    )
    assert again.returncode == 0 and "submitted" not in again.stdout, again.stdout
    assert again.stdout.strip().splitlines()[-1] == "2 of 2 runs done, 0 failed"

    status = subprocess.run(
        [sys.executable, "-m", "harness.cli", "status", str(out)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert status.strip().splitlines()[-1] == "2 runs: 2 done"
    assert status.count(".submitit") == 2


def test_a_job_killed_outright_leaves_its_run_lost(cluster, tmp_path):
    out = tmp_path / "sweep"
    env = os.environ | cluster.env | {"MUJOCO_GL": "egl", "PYTHONUNBUFFERED": "1"}
    command = _harness(*RUN, "--executor", "slurm", "--partition", cluster.partition)
    command += ["--cpus", "1", "--out", str(out)]
    submit = subprocess.run(
        [*command, "--no-wait"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120
    )
    assert submit.returncode == 0 and "submitted 1 runs" in submit.stdout, submit.stdout
    # The same command waits for the job it finds queued, rather than submitting it again.
    waiting = subprocess.Popen(
        command + ["--slurm-config", str(_poll_every_second(tmp_path))],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []

    def read() -> None:
        for line in waiting.stdout:
            lines.append(line)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    run = out / "drq" / "dmc" / "cartpole-swingup" / "seed_0"
    deadline = time.monotonic() + 120
    try:
        while not (
            any(line.startswith("waiting for 1 runs") for line in lines)
            and _json(run / "status.json").get("state") == "running"
        ):
            assert waiting.poll() is None and time.monotonic() < deadline, "".join(lines)
            time.sleep(0.3)
        job_id = _json(run / "job.json")["job_id"]
        cluster.run("scancel", "--signal=KILL", job_id)  # nothing in the job says a word
        waiting.wait(timeout=60)
    finally:
        if waiting.poll() is None:
            waiting.kill()
    reader.join(timeout=10)
    said = "".join(lines)
    assert waiting.returncode == 1, said
    assert "not submitted again" in said and "submitted 1 runs" not in said
    assert f"lost: drq {TASK} seed 0 (job {job_id}): Slurm no longer knows job {job_id}" in said
    assert said.strip().splitlines()[-1] == "0 of 1 runs done, 0 failed, 1 lost (rerun to resume)"
    assert _json(run / "status.json")["state"] == "running"  # nothing recorded a failure

    def status(*args: str) -> str:
        proc = subprocess.run(
            _harness("status", *args, str(out)),
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert proc.returncode == 0, proc.stderr
        return proc.stdout

    shown = status()
    assert f"lost: {run}: Slurm no longer knows job {job_id}" in shown, shown
    assert shown.strip().splitlines()[-1] == "1 runs: 1 lost"
    assert status("--watch", "1").strip().splitlines()[-1] == "1 runs: 1 lost"  # it ends


def _poll_every_second(tmp_path: Path) -> Path:
    path = tmp_path / "poll.json"
    path.write_text(json.dumps({"poll_seconds": 1}))
    return path


def test_sbatch_refusal_is_one_clear_line(cluster, tmp_path):
    env = os.environ | cluster.env | {"MUJOCO_GL": "egl"}
    proc = subprocess.run(
        [sys.executable, "-m", "harness.cli", "run", "--algo", "drq", "--task", TASK]
        + ["--preset", "debug", "--executor", "slurm", "--partition", "nosuchpartition"]
        + ["--out", str(tmp_path / "sweep")],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "sbatch refused the jobs" in lines[0], proc.stderr
    assert "partition" in lines[0].lower()
