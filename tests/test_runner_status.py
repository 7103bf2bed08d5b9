"""`harness status` on hand-built run folders (every state), and the Slurm settings."""

import json
import os
import socket
import subprocess
from pathlib import Path

import pytest

from harness.errors import UserError
from harness.executors import slurm
from harness.status import collect, render
from harness.store import MANIFEST


def write(path: Path, obj: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


def folder(root: Path, algo: str, seed: int) -> Path:
    return root / algo / "dmc" / "walker-walk" / f"seed_{seed}"


def config(algo: str, seed: int, variant: str = "") -> dict:
    return {
        "algo": algo.split("@")[0],
        "task": "dmc/walker-walk",
        "seed": seed,
        "variant": variant,
        "train": {"frames": 500000},
    }


def status(state: str, frames: int, ret: float | None = None, **extra) -> dict:
    return {
        "state": state,
        "error": None,
        "frames_done": frames,
        "frames_total": 500000,
        "last_eval_return": ret,
    } | extra


def attempt(pid: int, **extra) -> dict:
    return {"t_start": 0.0, "host": socket.gethostname(), "pid": pid} | extra


@pytest.fixture
def sweep(tmp_path):
    """One run in each state."""
    root = tmp_path
    done = folder(root, "drq", 0)
    write(done / "config.json", config("drq", 0))
    write(done / "status.json", status("done", 500000, 812.25))
    write(done / "job.json", {"executor": "local", "log": str(done / "run.log"), "attempts": []})

    running = folder(root, "drq", 1)  # alive: its pid is this test's
    write(running / "config.json", config("drq", 1))
    write(running / "status.json", status("running", 120000, 301.0))
    write(
        running / "job.json", {"log": str(running / "run.log"), "attempts": [attempt(os.getpid())]}
    )

    stopped = folder(root, "drq", 2)  # said running, but its process is gone
    dead = subprocess.Popen(["true"])
    dead.wait()
    write(stopped / "config.json", config("drq", 2))
    write(stopped / "status.json", status("running", 40000, 10.0))
    write(stopped / "job.json", {"attempts": [attempt(dead.pid)]})

    failed = folder(root, "smuco@seq_len=5", 0)
    write(failed / "config.json", config("smuco", 0, "seq_len=5"))
    log = root / ".submitit" / "7_3" / "7_3_0_log.out"
    write(failed / "status.json", status("failed", 0, error="NonFiniteLoss: q=nan", log=str(log)))

    manifest = {
        "smuco@seq_len=5/dmc/walker-walk/seed_1": {
            "algo": "smuco",
            "task": "dmc/walker-walk",
            "seed": 1,
            "variant": "seq_len=5",
            "frames_total": 500000,
            "job_id": "7_4",
            "log": str(root / ".submitit" / "7_4" / "7_4_0_log.out"),
        },
        "rad/dmc/walker-walk/seed_0": {
            "algo": "rad",
            "task": "dmc/walker-walk",
            "seed": 0,
            "variant": "",
            "frames_total": 500000,
        },
    }
    write(root / MANIFEST, manifest)
    return root


def test_every_state(sweep):
    runs = {(r.algo, r.variant, r.seed): r for r in collect(sweep)}
    assert {k: r.state for k, r in runs.items()} == {
        ("drq", "", 0): "done",
        ("drq", "", 1): "running",
        ("drq", "", 2): "stopped",
        ("rad", "", 0): "pending",
        ("smuco", "seq_len=5", 0): "failed",
        ("smuco", "seq_len=5", 1): "queued",
    }
    assert runs[("smuco", "seq_len=5", 1)].log.endswith("7_4_0_log.out")
    assert runs[("smuco", "seq_len=5", 0)].error == "NonFiniteLoss: q=nan"


def test_render_one_line_per_run_and_a_summary(sweep):
    text = render(collect(sweep), sweep)
    lines = text.splitlines()
    assert lines[0].split() == ["algorithm", "task", "seed", "state", "frames", "return", "log"]
    assert lines[1].split()[:6] == ["drq", "dmc/walker-walk", "0", "done", "500000/500000", "812.2"]
    assert lines[1].endswith("run.log")
    assert lines[4].split()[:6] == ["rad", "dmc/walker-walk", "0", "pending", "0/500000", "-"]
    assert lines[5].split()[0] == "smuco@seq_len=5" and lines[5].endswith("7_3_0_log.out")
    assert lines[-2].startswith("failed: ") and lines[-2].endswith("NonFiniteLoss: q=nan")
    assert lines[-1] == "6 runs: 1 done, 1 running, 1 stopped, 1 queued, 1 pending, 1 failed"


def test_status_cli(cli, sweep, tmp_path):
    proc = cli("status", str(sweep), check=True)
    assert proc.stdout.strip().splitlines()[-1].startswith("6 runs: 1 done")
    proc = cli("status", str(tmp_path / "nowhere"))
    assert proc.returncode == 2 and "no such folder" in proc.stderr


# -- Slurm settings: defaults < --slurm-config < command line


def test_slurm_settings_precedence(tmp_path):
    toml = tmp_path / "cluster.toml"
    toml.write_text('[slurm]\npartition = "gpu"\ntime = 240\nsetup = ["module load cuda"]\n')
    settings = slurm.load_settings(toml, {"time": 60, "partition": None})
    assert settings["partition"] == "gpu" and settings["time"] == 60
    assert settings["setup"] == ["module load cuda"] and settings["array_parallelism"] == 256
    js = tmp_path / "cluster.json"
    js.write_text(json.dumps({"mem": 16, "additional_parameters": {"mail-type": "END"}}))
    assert slurm.load_settings(js, {})["mem"] == 16


@pytest.mark.parametrize(
    "text, needle",
    [
        ('{"partiton": "gpu"}', "unknown setting 'partiton'; valid settings: partition"),
        ('{"time": "long"}', "time='long' should be a int"),
        ("{not json", "not valid JSON"),
        ('{"time": 0}', "time=0 must be >= 1"),
    ],
)
def test_bad_slurm_config(tmp_path, text, needle):
    path = tmp_path / "cluster.json"
    path.write_text(text)
    with pytest.raises(UserError, match=needle.replace("(", r"\(").replace("[", r"\[")):
        slurm.load_settings(path, {})


def test_slurm_executor_without_slurm_is_one_clear_error(monkeypatch, tmp_path):
    monkeypatch.setattr(slurm.shutil, "which", lambda name: None)
    with pytest.raises(UserError, match="no Slurm commands.*valid executors here: inline, local"):
        slurm.run_slurm(
            [],
            tmp_path,
            slurm.load_settings(None, {}),
            wait=True,
            device="cpu",
            threads=1,
            tensorboard=False,
        )


def test_a_slurm_job_that_vanished_without_a_word_leaves_its_run_lost(
    monkeypatch, tmp_path, capsys
):
    from harness.executors.common import Counts, summary_line
    from harness.runner import expand

    (run,) = expand(["drq"], ["dmc/cartpole-swingup"], None, 1, "debug", tmp_path)
    write(run.path / "config.json", run.config.to_dict())
    write(run.path / "status.json", status("running", 1000))  # then the job was killed
    write(run.path / "job.json", {"executor": "slurm", "job_id": "9_0", "attempts": []})
    monkeypatch.setattr(slurm, "active_jobs", lambda: {})
    counts = Counts()
    log = str(tmp_path / ".submitit" / "9_0" / "9_0_0_log.out")
    slurm._wait({run.path: (run, "9_0", log)}, tmp_path, 0.01, counts)
    assert (counts.done, counts.failed, counts.lost) == (0, 0, 1)
    assert summary_line(counts, 1) == "0 of 1 runs done, 0 failed, 1 lost (rerun to resume)"
    assert json.loads((run.path / "status.json").read_text())["state"] == "running"  # resumable
    assert (
        "lost: drq dmc/cartpole-swingup seed 0 (job 9_0): Slurm no longer knows job 9_0; "
        "rerun `harness run` to resume"
    ) in capsys.readouterr().out


def test_a_slurm_job_that_submitit_ended_with_an_error_fails_its_run(monkeypatch, tmp_path):
    from submitit.core.utils import JobPaths, cloudpickle_dump

    from harness.executors.common import Counts
    from harness.runner import expand

    (run,) = expand(["drq"], ["dmc/cartpole-swingup"], None, 1, "debug", tmp_path)
    write(run.path / "status.json", status("running", 1000))
    paths = JobPaths(tmp_path / ".submitit" / "%j", job_id="9_0")
    paths.result_pickle.parent.mkdir(parents=True)
    because = "UncompletedJobError: Job not requeued because: timed-out too many times."
    cloudpickle_dump(
        ("error", f"Traceback (most recent call last):\n{because}\n"), paths.result_pickle
    )
    monkeypatch.setattr(slurm, "active_jobs", lambda: {})
    counts = Counts()
    slurm._wait({run.path: (run, "9_0", str(paths.stdout))}, tmp_path, 0.01, counts)
    assert (counts.failed, counts.lost) == (1, 0)
    saved = json.loads((run.path / "status.json").read_text())
    assert saved["state"] == "failed" and saved["log"] == str(paths.stdout)
    assert saved["error"] == f"Slurm job 9_0 ended without finishing the run ({because})"
