"""`--executor local` through the real CLI on the debug preset: the cap on parallel runs holds,
a crashing run does not stop the others, the running runs' progress lines, and a run killed
with kill -9 resumes."""

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT, run_cli

TASK = "dmc/cartpole-swingup"
BASE = ("run", "--algo", "drq", "--task", TASK, "--preset", "debug", "--threads", "1")


def _json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return {}


def eval_rows(run: Path) -> list[tuple[int, int, str]]:
    with open(run / "eval.csv") as f:
        return [(int(r["frame"]), int(r["episode"]), r["return"]) for r in csv.DictReader(f)]


def seed_dir(out: Path, seed: int) -> Path:
    return out / "drq" / "dmc" / "cartpole-swingup" / f"seed_{seed}"


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """Three runs, two workers; seed 1 crashes at once (its checkpoint is garbage)."""
    out = tmp_path_factory.mktemp("local")
    seed_dir(out, 1).mkdir(parents=True)
    (seed_dir(out, 1) / "checkpoint.pt").write_bytes(b"not a checkpoint")
    proc = run_cli(
        *BASE,
        *("--seeds", "3", "--executor", "local", "--workers", "2", "--out", str(out)),
        *("--progress-every", "0.5"),
    )
    return out, proc


def test_at_most_workers_runs_at_once(sweep):
    out, proc = sweep
    assert "at most 2 runs at once, 1 threads each" in proc.stdout
    spans = []
    for seed in range(3):
        for attempt in _json(seed_dir(out, seed) / "job.json")["attempts"]:
            spans.append((attempt["t_start"], attempt["t_end"]))
    assert len(spans) == 3
    # The most attempts alive at one instant: at a start, count the spans that contain it.
    peak = max(sum(s <= t < e for s, e in spans) for t, _ in spans)
    assert peak == 2  # the cap held, and it did run in parallel


def test_a_crashing_run_does_not_stop_the_others(sweep):
    out, proc = sweep
    assert proc.returncode == 1, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert lines[-1] == "2 of 3 runs done, 1 failed"
    crashed = seed_dir(out, 1)
    assert any(
        line.startswith(f"failed: {crashed}: ") and f"(log: {crashed / 'run.log'})" in line
        for line in lines
    ), proc.stdout
    status = _json(crashed / "status.json")
    assert status["state"] == "failed" and status["error"]
    assert status["log"] == str(crashed / "run.log")
    assert "Traceback" in (crashed / "run.log").read_text()  # the worker's output went there
    assert (crashed / "error.log").exists()
    for seed in (0, 2):
        assert _json(seed_dir(out, seed) / "status.json")["state"] == "done"
        assert [f for f, *_ in eval_rows(seed_dir(out, seed))] == [0, 1000, 2000]


def test_progress_lines_show_every_running_run_while_it_trains(sweep):
    """Its stdout is not a terminal: every --progress-every seconds, a line per running run."""
    _, proc = sweep
    lines = proc.stdout.splitlines()
    for seed in (0, 2):
        label = f"drq {TASK} seed {seed}"
        shown = [line for line in lines if re.fullmatch(rf"{label} +\d+/2000 frames  .*", line)]
        live = r"  \d+ frames/s  return -?\d+\.\d  .*\d+s left"
        assert any(re.search(live, line) for line in shown), proc.stdout
        assert lines.index(shown[0]) < lines.index(f"done: {label}")  # while it trained


def test_status_lists_every_run_with_its_log(sweep, cli):
    out, _ = sweep
    proc = cli("status", str(out), "--watch", "0.1", check=True)  # all finished: one refresh
    lines = proc.stdout.strip().splitlines()
    assert lines[-1] == "3 runs: 2 done, 1 failed"
    rows = [line.split() for line in lines if line.startswith("drq ")]
    assert [(r[2], r[3], r[4]) for r in rows] == [
        ("0", "done", "2000/2000"),
        ("1", "failed", "0/2000"),
        ("2", "done", "2000/2000"),
    ]
    assert all(r[-1].endswith("run.log") for r in rows)
    float(rows[0][5])  # the last evaluation's return


def _wait_for(predicate, timeout: float = 180.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError("the run did not get there in time")
        time.sleep(0.1)


def test_kill_9_of_a_local_run_then_resume(sweep, tmp_path):
    reference, _ = sweep
    run = seed_dir(tmp_path, 0)
    argv = [sys.executable, "-m", "harness.cli", *BASE, "--executor", "local"]
    argv += ["--workers", "1", "--out", str(tmp_path)]
    env = os.environ | {"MUJOCO_GL": "egl"}
    proc = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True)
    # Kill the worker after its checkpoint at frame 1000, mid-way through the run.
    _wait_for(lambda: (_json(run / "status.json").get("frames_done") or 0) >= 1000)
    os.kill(_json(run / "job.json")["attempts"][-1]["pid"], signal.SIGKILL)
    stdout, _ = proc.communicate(timeout=60)
    assert proc.returncode == 1
    assert stdout.strip().splitlines()[-1] == "0 of 1 runs done, 1 failed"
    status = _json(run / "status.json")
    assert status["state"] == "failed" and "SIGKILL" in status["error"]
    # The same command resumes it: every evaluation exactly once, the same returns as the
    # uninterrupted run.
    again = run_cli(*argv[3:], check=True)
    assert again.stdout.strip().splitlines()[-1] == "1 of 1 runs done, 0 failed"
    assert eval_rows(run) == eval_rows(seed_dir(reference, 0))
    attempts = _json(run / "job.json")["attempts"]
    assert len(attempts) == 2 and attempts[-1]["resumed_from_frame"] >= 1000
