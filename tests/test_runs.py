"""Whole runs through the real CLI on the debug preset: smoke, skip, resume after kill -9,
determinism, and refusing to mix configs in one folder."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT

TASK = "dmc/cartpole-swingup"


def files(run: Path) -> dict[str, bytes]:
    """Every result file's bytes (the lock file holds the pid of its last holder)."""
    return {p.name: p.read_bytes() for p in run.iterdir() if p.is_file() and p.name != "run.lock"}


def eval_rows(path: Path) -> list[tuple[int, int, str]]:
    with open(path / "eval.csv") as f:
        return [(int(r["frame"]), int(r["episode"]), r["return"]) for r in csv.DictReader(f)]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One uninterrupted debug run of each algorithm."""
    from conftest import run_cli

    out = tmp_path_factory.mktemp("reference")
    proc = run_cli(
        "run",
        "--algo",
        "rad,drq",
        "--task",
        TASK,
        "--preset",
        "debug",
        "--seeds",
        "1",
        "--out",
        str(out),
        "--threads",
        "1",
        check=True,
    )
    return out, proc


@pytest.mark.parametrize("algo", ["rad", "drq"])
def test_smoke_run_writes_the_run_folder(reference, algo):
    out, proc = reference
    run = out / algo / "dmc" / "cartpole-swingup" / "seed_0"
    assert "2 of 2 runs done, 0 failed" in proc.stdout
    assert str(out / algo / "dmc") in proc.stdout  # it says where the curves went
    rows = eval_rows(run)
    assert [(f, k) for f, k, _ in rows] == [(0, 0), (1000, 0), (2000, 0)]
    assert all(0.0 <= float(r) <= 1000.0 for *_, r in rows)
    status = json.loads((run / "status.json").read_text())
    assert status["state"] == "done" and status["frames_done"] == 2000
    config = json.loads((run / "config.json").read_text())
    assert config["algo"] == algo and config["preset"] == "debug"
    assert config["device"] == "cpu" and config["versions"]["torch"]
    with open(run / "train.csv") as f:
        train = list(csv.DictReader(f))
    assert len(train) == 2 and float(train[-1]["fps"]) > 0
    assert train[-1]["critic_loss"] != ""  # updates ran and logged their losses
    assert (run / "checkpoint.pt").stat().st_size > 0


def test_a_run_with_two_of_the_models_cameras(cli, tmp_path):
    """DrQ stacks cheetah's side and back cameras on channels; episodes of 10 agent steps
    (action repeat 100) keep it to seconds."""
    cli("run", "--algo", "drq", "--task", "dmc/cheetah-run", "--preset", "debug", "--seeds", "1",
        "--set", "cameras=0,1", "--set", "action_repeat=100", "--set", "seed_steps=4",
        "--threads", "1", "--no-progress", "--out", str(tmp_path), check=True)  # fmt: skip
    run = tmp_path / "drq" / "dmc" / "cheetah-run" / "seed_0"
    config = json.loads((run / "config.json").read_text())
    assert config["train"]["cameras"] == config["cameras"] == [0, 1]
    assert [(f, k) for f, k, _ in eval_rows(run)] == [(0, 0), (1000, 0), (2000, 0)]
    with open(run / "train.csv") as f:
        assert [r["critic_loss"] != "" for r in csv.DictReader(f)] == [True, True]


def test_rerun_skips_finished_runs(reference, cli):
    out, _ = reference
    run = out / "drq" / "dmc" / "cartpole-swingup" / "seed_0"
    before = files(run)
    start = time.perf_counter()
    cli("run", "--algo", "drq", "--task", TASK, "--preset", "debug", "--out", str(out), check=True)
    assert time.perf_counter() - start < 30
    after = files(run)
    assert after == before


def test_a_different_config_in_the_same_folder_is_refused(reference, cli):
    out, _ = reference
    run = out / "drq" / "dmc" / "cartpole-swingup" / "seed_0"
    before = files(run)
    proc = cli(
        "run",
        "--algo",
        "drq",
        "--task",
        TASK,
        "--preset",
        "debug",
        "--out",
        str(out),
        "--set",
        "batch_size=4",
    )
    assert proc.returncode == 2
    line = proc.stderr.strip()
    assert (
        len(line.splitlines()) == 1 and "different config" in line and "batch_size: 8 -> 4" in line
    )
    assert files(run) == before


def test_same_seed_same_evaluation_returns(reference, cli, tmp_path):
    out, _ = reference
    cli(
        "run",
        "--algo",
        "rad",
        "--task",
        TASK,
        "--preset",
        "debug",
        "--out",
        str(tmp_path),
        "--threads",
        "1",
        check=True,
    )
    run = Path("rad/dmc/cartpole-swingup/seed_0")
    assert eval_rows(tmp_path / run) == eval_rows(out / run)


def _start(out: Path) -> subprocess.Popen:
    env = os.environ | {"MUJOCO_GL": "egl"}
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "harness.cli",
            "run",
            "--algo",
            "drq",
            "--task",
            TASK,
            "--preset",
            "debug",
            "--out",
            str(out),
            "--threads",
            "1",
            "--no-progress",
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def _wait_for(predicate, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError("the run did not get there in time")
        time.sleep(0.05)


def test_kill_9_then_resume_loses_and_repeats_no_evaluation(reference, tmp_path):
    out, _ = reference
    run = tmp_path / "drq" / "dmc" / "cartpole-swingup" / "seed_0"
    # Kill 1: just after the first checkpoint lands (mid-way through the first episode).
    proc = _start(tmp_path)
    _wait_for(lambda: (run / "checkpoint.pt").exists())
    time.sleep(0.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    # Kill 2: while the second evaluation is being written, or close to it.
    proc = _start(tmp_path)
    _wait_for(lambda: (run / "eval.csv").exists() and len(eval_rows(run)) >= 2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    status = json.loads((run / "status.json").read_text())
    assert status["state"] == "running"  # killed: nothing had the chance to say otherwise
    # Resume to the end: every evaluation exactly once, and the same numbers as the
    # uninterrupted run (the checkpoint holds every RNG, the replay and the optimizers).
    proc = _start(tmp_path)
    assert proc.wait(timeout=300) == 0
    assert eval_rows(run) == eval_rows(out / "drq" / "dmc" / "cartpole-swingup" / "seed_0")
    assert json.loads((run / "status.json").read_text())["state"] == "done"


def _debug(out: Path, *extra: str) -> list[str]:
    return ["run", "--algo", "rad", "--task", TASK, "--preset", "debug", "--out", str(out),
            "--threads", "1", *extra]  # fmt: skip


def test_extend_continues_a_finished_run_as_if_started_with_the_larger_budget(
    reference, cli, tmp_path
):
    out, _ = reference
    run = tmp_path / "rad" / "dmc" / "cartpole-swingup" / "seed_0"
    cli(*_debug(tmp_path, "--frames", "1000"), check=True)
    assert [f for f, *_ in eval_rows(run)] == [0, 1000]
    before = files(run)
    # A larger budget alone is refused, and the error says how to extend.
    proc = cli(*_debug(tmp_path, "--frames", "2000"))
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "budget of 1000 frames, not 2000" in proc.stderr and "--extend" in proc.stderr
    assert files(run) == before
    # --extend resumes from the 1000-frame checkpoint: the rows equal the 2000-frame run's.
    proc = cli(*_debug(tmp_path, "--frames", "2000", "--extend"), check=True)
    assert "1 runs continue to a larger budget" in proc.stdout
    assert eval_rows(run) == eval_rows(out / "rad" / "dmc" / "cartpole-swingup" / "seed_0")
    config = json.loads((run / "config.json").read_text())
    assert config["train"]["frames"] == 2000
    [record] = config["extensions"]
    assert (record["from_frames"], record["to_frames"]) == (1000, 2000)
    assert record["versions"]["torch"] and "git_commit" in record
    status = json.loads((run / "status.json").read_text())
    assert (status["state"], status["frames_done"], status["frames_total"]) == ("done", 2000, 2000)
    # A budget only grows; the same budget again is a plain skip.
    before = files(run)
    proc = cli(*_debug(tmp_path, "--frames", "1000", "--extend"))
    assert proc.returncode == 2 and "would shorten it" in proc.stderr
    cli(*_debug(tmp_path, "--frames", "2000", "--extend"), check=True)
    assert files(run) == before


def test_extend_refuses_other_differences_and_off_schedule_budgets(cli, tmp_path):
    every = ["--set", "eval_every_frames=2000"]
    cli(*_debug(tmp_path, "--frames", "1000", *every), check=True)
    run = tmp_path / "rad" / "dmc" / "cartpole-swingup" / "seed_0"
    before = files(run)
    proc = cli(*_debug(tmp_path, "--frames", "2000", "--extend", *every))
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "not a multiple of eval_every_frames=2000" in proc.stderr
    proc = cli(*_debug(tmp_path, "--frames", "2000", "--extend", *every, "--set", "batch_size=4"))
    assert proc.returncode == 2 and "different config" in proc.stderr
    assert files(run) == before


def test_curves_without_a_checkpoint_are_refused_then_restarted_aside(reference, cli, tmp_path):
    import shutil

    src = reference[0] / "drq" / "dmc" / "cartpole-swingup" / "seed_0"
    out = tmp_path / "out"
    run = out / "drq" / "dmc" / "cartpole-swingup" / "seed_0"
    shutil.copytree(src, run)
    (run / "checkpoint.pt").unlink()
    base = ("run", "--algo", "drq", "--task", TASK, "--preset", "debug", "--out", str(out))
    # A finished run whose checkpoint is gone cannot be extended: its curves would be lost.
    before = files(run)
    proc = cli(*base, "--frames", "3000", "--extend")
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "no checkpoint.pt" in proc.stderr and "--restart" in proc.stderr
    assert files(run) == before  # config.json was not extended either
    # Nor can an unfinished one be resumed.
    status = json.loads((run / "status.json").read_text()) | {"state": "running"}
    (run / "status.json").write_text(json.dumps(status))
    before = files(run)
    proc = cli(*base)
    assert proc.returncode == 2 and "--restart" in proc.stderr
    assert files(run) == before
    # --restart moves every file aside, unchanged, and trains the run again from frame 0.
    proc = cli(*base, "--restart", "--threads", "1", check=True)
    (aside,) = run.glob(".restart-*")
    assert {p.name: p.read_bytes() for p in aside.iterdir()} == {
        k: v for k, v in before.items() if k != "run.log"
    }
    assert eval_rows(run) == eval_rows(src)  # the same seed gives the same run again
    assert json.loads((run / "status.json").read_text())["state"] == "done"
