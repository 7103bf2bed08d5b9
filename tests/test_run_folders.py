"""One reading of a run folder: `harness status`, the executors and the aggregation agree on
every awkward folder, because all three read it through `store.RunFolder`."""

import json
import socket
import subprocess

import pytest

from harness import store
from harness.aggregate.results import load_results
from harness.errors import UserError
from harness.status import collect

TASK = "dmc/cartpole-swingup"


def _config(seed: int, frames: int = 2000) -> dict:
    return {
        "format": 1,
        "algo": "drq",
        "task": TASK,
        "suite": "dmc",
        "seed": seed,
        "preset": "debug",
        "variant": "",
        "train": {"frames": frames, "eval_every_frames": 1000, "eval_episodes": 1},
        "agent": {},
        "return_range": [0.0, 1000.0],
    }


def _eval(path, frames):
    rows = [{"frame": f, "episode": 0, "return": 100.0 + f / 100, "length": 125} for f in frames]
    (path / "eval.csv").write_text(store.csv_text(store.EVAL_COLUMNS, rows))


def _write(path, config=None, status=None, job=None, frames=()):
    path.mkdir(parents=True)
    for name, value in (("config.json", config), ("status.json", status), ("job.json", job)):
        if value is not None:
            (path / name).write_text(json.dumps(value))
    if frames:
        _eval(path, frames)


def _dead_pid() -> int:
    proc = subprocess.Popen(["true"])
    proc.wait()
    return proc.pid


@pytest.fixture
def awkward(tmp_path):
    """A results folder holding one run in each awkward state, and the state each must have."""
    root = tmp_path / "results"

    def seed(k):
        return store.run_dir(root, "drq", TASK, k)

    done = {"state": "done", "frames_done": 2000, "frames_total": 2000}
    _write(seed(0), _config(0), done, frames=(0, 1000, 2000))
    # A run whose config.json was lost: its curves cannot be counted or resumed.
    _write(seed(1), None, {"state": "running", "frames_done": 1000}, frames=(0, 1000))
    # Said running, but its process on this host is gone.
    attempt = {"host": socket.gethostname(), "pid": _dead_pid(), "start": "t"}
    _write(
        seed(2),
        _config(2),
        {"state": "running", "frames_done": 1000},
        {"executor": "local", "attempts": [attempt]},
        frames=(0, 1000),
    )
    # Done at 2000 frames, then `--extend`ed to 4000: config.json holds the new budget.
    _write(seed(3), _config(3, frames=4000), done, frames=(0, 1000, 2000))
    # Failed while its spec was rebuilt, before any config.json was written.
    _write(seed(4), None, {"state": "failed", "error": "RuntimeError: spec"})
    # Submitted to Slurm; Slurm no longer knows the job.
    slurm_attempt = {"host": "node-1", "pid": 1, "job_id": "77_0", "start": "t"}
    _write(
        seed(5),
        _config(5),
        {"state": "running", "frames_done": 1000},
        {"executor": "slurm", "job_id": "77_0", "attempts": [slurm_attempt]},
        frames=(0, 1000),
    )
    # Expanded, not started.
    store.update_manifest(root, {seed(6): {"algo": "drq", "task": TASK, "seed": 6}})
    # A copy of seed 0 under a hidden folder, with other numbers: never a run.
    copy = root / ".old" / "drq" / "dmc" / "cartpole-swingup" / "seed_0"
    _write(copy, _config(0), done, frames=(0, 1000, 2000))
    (copy / "eval.csv").write_text("frame,episode,return,length\n0,0,999,125\n")
    expected = {
        0: "done",
        1: "broken",
        2: "stopped",
        3: "stopped",
        4: "failed",
        5: "lost",
        6: "pending",
    }
    return root, expected


def test_status_and_aggregation_agree_on_every_awkward_folder(awkward, monkeypatch):
    root, expected = awkward
    # Without word from Slurm (the aggregation never asks a cluster), the run on node-1 is
    # taken at its status.json's word, by both.
    monkeypatch.setattr("harness.status._slurm_jobs", lambda root: None)
    shown = {r.seed: r.state for r in collect(root)}
    assert shown == expected | {5: "running"}

    results = load_results(root)
    counted = {r.seed: r.state for r in results.runs}
    assert counted == {k: s for k, s in shown.items() if k not in (1, 4, 6)}
    reported = {p.where.rsplit("seed_", 1)[1]: p.kind for p in results.problems}
    assert {k: reported[str(k)] for k in (1, 2, 3, 4, 5, 6)} == {
        k: shown[k] for k in (1, 2, 3, 4, 5, 6)
    }
    # The copy under .old/ is not read: seed 0's numbers are the real folder's.
    (seed0,) = [r for r in results.runs if r.seed == 0]
    assert [e.mean for e in seed0.evaluations] == [100.0, 110.0, 120.0]
    assert [r.seed for r in results.usable] == [0, 2, 3, 5]


def test_a_run_whose_slurm_job_is_gone_is_lost(awkward, monkeypatch):
    root, expected = awkward
    monkeypatch.setattr("harness.status._slurm_jobs", lambda root: set())  # Slurm knows no job
    assert {r.seed: r.state for r in collect(root)} == expected
    monkeypatch.setattr("harness.status._slurm_jobs", lambda root: {"77_0"})
    assert {r.seed: r.state for r in collect(root)}[5] == "running"


def test_the_executors_skip_only_the_done_run_and_refuse_curves_without_a_checkpoint(awkward):
    root, expected = awkward
    folders = {k: store.RunFolder(store.run_dir(root, "drq", TASK, k)) for k in expected}
    assert [k for k, f in folders.items() if f.is_done()] == [0]
    # Seeds 2, 3 and 5 have curves but no checkpoint: training them would start over.
    for k in (2, 3, 5):
        with pytest.raises(UserError, match="--restart"):
            folders[k].check_resumable()
    folders[0].check_resumable()  # done: nothing to train
    folders[6].check_resumable()  # nothing written yet


def test_restart_moves_the_curves_aside_and_keeps_them(awkward):
    root, _ = awkward
    folder = store.RunFolder(store.run_dir(root, "drq", TASK, 2))
    before = folder.eval_file.read_bytes()
    aside = folder.move_aside()
    assert aside.parent == folder.path and aside.name.startswith(".restart-")
    assert (aside / "eval.csv").read_bytes() == before
    assert not folder.eval_file.exists() and not folder.config_file.exists()
    folder.check_resumable()  # nothing left to lose
    # The moved-aside files are never read as a run.
    assert all(".restart-" not in str(f.path) for f in store.find_runs(root))


def test_one_writer_of_failed_keeps_the_first_error_and_adds_the_log(tmp_path):
    folder = store.RunFolder(tmp_path / "run")
    folder.path.mkdir()
    assert folder.mark_failed("RuntimeError: first", None, "Traceback: first")
    assert folder.mark_failed("worker killed by SIGKILL", tmp_path / "run.log")
    status = folder.status()
    assert status["state"] == "failed" and status["error"] == "RuntimeError: first"
    assert status["log"] == str(tmp_path / "run.log")
    assert folder.error_file.read_text() == "Traceback: first"
    # A done run is never marked failed, and a run another process holds is left alone.
    folder.write_status({"state": "done"})
    assert not folder.mark_failed("late")
    folder.write_status({"state": "running"})
    with folder.lock():
        assert not folder.mark_failed("busy")
    assert folder.status()["state"] == "running"
