"""A kill at any write of a run, then a rerun: the run ends as if it had never been stopped.

Deterministic fault injection, not timing. Every write the store makes passes through
`harness.store.files.io_point`, which counts it and can end the process at the Nth, as a kill
would (`os._exit`, no cleanup): either just before the write starts or, torn, part way through
its bytes. A short fake-env run is trained once without a fault, to count its writes; then for
every N a forked process trains the same run from an empty folder and is killed at write N,
and this process resumes it the way a rerun of `harness run` does (`train_run` with the Run).
The curves must equal the uninterrupted run's: every evaluation row once, eval.csv byte for
byte, train.csv row for row but for its frames/s, the run done at its budget, no temporary
file left. The same for `--extend`: a finished run killed at any write of its extension.
"""

import csv
import json
import os
import shutil
import signal
import sys
import traceback
from pathlib import Path

import pytest
import torch
from test_loop import FakeAgent, config, run_as_executor

from harness.runner import Run, expand, extend_budgets, record_expansion
from harness.store import files

BUDGET = 4000
EXTEND_FROM = 2000
TASK = "dmc/cartpole-swingup"
SETTINGS = {"eval_every_frames": "1000", "eval_episodes": "2", "seed_steps": "100"}
"""The settings of test_loop's `config()`, as `harness run --set` gives them."""
MODES = pytest.mark.parametrize(
    "torn", [0.0, 0.01, 0.5, 0.99], ids=["before", "torn-1%", "torn-50%", "torn-99%"]
)
"""Where a kill lands: before the write, or after that fraction of its bytes."""


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    # Forked children run torch (torch.save) safely only without an intra-op thread pool.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def train(run: Run, agent: FakeAgent | None = None) -> tuple[str, str | None]:
    return run_as_executor(run.config, run.path, agent or FakeAgent())


def killed_at(n: int, torn: float, work) -> None:
    """Runs `work()` in a forked process that `io_point` ends at its `n`th write."""
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            signal.alarm(60)
            files._writes, files._fault_at, files._fault_torn = 0, n, torn
            work()
            code = 0
        except BaseException:
            traceback.print_exc()
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    code = os.waitstatus_to_exitcode(status)
    assert code == files.FAULT_EXIT, f"write {n}: the process was not killed there (exit {code})"


def where(torn: float) -> str:
    return f"kills {format(torn, '.0%')} into a write" if torn else "kills before a write"


def rows(path: Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


def curves(path: Path) -> tuple[bytes, list[dict]]:
    """eval.csv's bytes and train.csv's rows without their frames/s (a timing)."""
    train_rows = [{k: v for k, v in r.items() if k != "fps"} for r in rows(path / "train.csv")]
    return (path / "eval.csv").read_bytes(), train_rows


def read(path: Path) -> dict:
    return json.loads(path.read_text())


def assert_resumed_exactly(path: Path, reference: Path, n: int, root: Path | None = None) -> None:
    evals = [(r["frame"], r["episode"]) for r in rows(path / "eval.csv")]
    assert len(evals) == len(set(evals)), f"write {n}: an evaluation row is repeated"
    assert curves(path) == curves(reference), f"write {n}: the curves differ"
    status = read(path / "status.json")
    assert (status["state"], status["frames_done"], status["error"]) == ("done", BUDGET, None), n
    temporaries = sorted(str(p) for p in (root or path).rglob(".*.tmp"))
    assert not temporaries, f"write {n}: temporary files left: {temporaries}"


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run: its folder, its number of writes, its agent's updates."""
    path = tmp_path_factory.mktemp("reference")
    agent = FakeAgent()
    before = files._writes
    assert train(Run(config(BUDGET), path), agent) == ("done", None)
    return path, files._writes - before, agent.updates


@MODES
def test_a_kill_at_any_write_resumes_exactly(reference, tmp_path, torn):
    ref, writes, updates = reference
    # job.json, config.json and status.json at the start; checkpoint, eval.csv and status.json
    # at each of the 5 evaluations; a train.csv row per episode (4); status.json and job.json
    # at the end. Fewer means some write has stopped passing through io_point.
    assert writes >= 3 + 3 * 5 + 4 + 2
    started_over = []
    for n in range(1, writes + 1):
        run = Run(config(BUDGET), tmp_path / f"kill_{n}")
        killed_at(n, torn, lambda run=run: train(run))
        if not run.path.joinpath("checkpoint.pt").exists():
            started_over.append(n)
            assert not [p for p in ("eval.csv", "train.csv") if (run.path / p).exists()], n
        # What the killed process left, read as the harness reads it (None when unreadable).
        finished = (files.read_json(run.path / "status.json") or {}).get("state") == "done"
        agent = FakeAgent()
        assert train(run, agent) == ("done", None), f"write {n}"
        assert_resumed_exactly(run.path, ref, n)
        if not finished:
            assert agent.updates == updates, f"write {n}: the agent's state was not restored"
        attempts = read(run.path / "job.json")["attempts"]
        # The killed process recorded its attempt with write 1 (RunFolder.begin_attempt).
        assert len(attempts) == (1 if n == 1 else 2), f"write {n}: an attempt was lost"
        assert attempts[-1]["outcome"] == "done", n
        if n in started_over:
            assert attempts[-1]["resumed_from_frame"] is None, n
        shutil.rmtree(run.path)
    # A kill before the first checkpoint leaves nothing to resume: the rerun starts over.
    assert started_over == list(range(1, len(started_over) + 1)) and started_over
    print(
        f"\n{where(torn)}: {writes} kill points, all resumed exactly; "
        f"writes 1-{len(started_over)} precede the first checkpoint and start over"
    )


def extension(out: Path) -> Run:
    """What `harness run ... --frames BUDGET --extend` does before it trains the run."""
    [run] = expand(["drq"], [TASK], None, 1, "debug", out, BUDGET, SETTINGS, extend=True)
    extend_budgets([run])
    record_expansion(out, [run])
    return run


@pytest.fixture(scope="module")
def extended(tmp_path_factory, reference):
    """A run trained to EXTEND_FROM frames, then extended without a fault: the folder it
    starts from, the writes before training resumes, and the writes in all."""
    base = tmp_path_factory.mktemp("extend_base")
    [run] = expand(["drq"], [TASK], None, 1, "debug", base, EXTEND_FROM, SETTINGS)
    assert run.config.to_dict() == config(EXTEND_FROM).to_dict()
    assert train(run) == ("done", None)
    out = tmp_path_factory.mktemp("extend_reference")
    shutil.copytree(base, out, dirs_exist_ok=True)
    agent = FakeAgent()
    before = files._writes
    run = extension(out)
    setup = files._writes - before
    assert train(run, agent) == ("done", None)
    ref, _, updates = reference
    assert_resumed_exactly(run.path, ref, 0, out)
    assert agent.updates == updates
    return base, setup, files._writes - before


@MODES
def test_a_kill_at_any_write_of_an_extension_resumes_exactly(reference, extended, tmp_path, torn):
    ref, _, updates = reference
    base, setup, writes = extended
    # config.json and the manifest; then job.json, eval.csv (rewritten from the checkpoint) and
    # status.json; a train.csv row and 3 evaluation writes for each of the 2 new episodes;
    # status.json and job.json at the end.
    assert setup >= 2 and writes >= setup + 3 + 4 * 2 + 2
    for n in range(1, writes + 1):
        out = tmp_path / f"kill_{n}"
        shutil.copytree(base, out)
        killed_at(n, torn, lambda out=out: train(extension(out)))
        agent = FakeAgent()
        run = extension(out)
        status = files.read_json(run.path / "status.json") or {}
        finished = status.get("state") == "done" and status.get("frames_done") == BUDGET
        assert train(run, agent) == ("done", None), f"write {n}"
        assert_resumed_exactly(run.path, ref, n, out)
        if not finished:
            assert agent.updates == updates, f"write {n}: the agent's state was not restored"
        saved = read(run.path / "config.json")
        assert saved["train"]["frames"] == BUDGET, n
        assert [(e["from_frames"], e["to_frames"]) for e in saved["extensions"]] == [
            (EXTEND_FROM, BUDGET)
        ], f"write {n}: the extension is not recorded once"
        attempts = read(run.path / "job.json")["attempts"]
        # The killed process's first write in train_run records its attempt (job.json).
        killed_attempt = n > setup + 1
        assert len(attempts) == 2 + killed_attempt, f"write {n}: an attempt was lost"
        assert attempts[-1]["outcome"] == "done", n
        shutil.rmtree(out)
    print(f"\n{where(torn)} of an extension: {writes} kill points, all resumed exactly")
