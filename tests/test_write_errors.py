"""Every bad place to write: one error line, exit code 2, and nothing already written lost.

The full disk is a real one: a tmpfs of `DISK` bytes where this process may mount one (as
root), else a per-file size limit (RLIMIT_FSIZE, with SIGXFSZ ignored so that a write past it
fails with EFBIG) on the processes the test starts."""

import contextlib
import os
import resource
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from conftest import ROOT
from synthetic import write_run
from test_loop import FakeAgent, FakeEnv, config, rows, run

from harness import store
from harness.cli import main
from harness.executors.common import train_run
from harness.runner import Run

TASK = "dmc/cartpole-swingup"
DISK = 1536 * 1024
"""Room for the fake run's checkpoint at 2000 frames beside the one before it (0.8 + 0.4 MB),
not for the one at 3000 beside that (1.2 + 0.8 MB)."""
FILE_LIMIT = 1_000_000
"""Without a tmpfs: the size past which a file cannot grow (the checkpoint at 3000 frames)."""

COMMAND = [
    *("run", "--algo", "drq", "--task", TASK, "--preset", "debug", "--frames", "4000"),
    *("--set", "eval_every_frames=1000", "--set", "eval_episodes=2", "--set", "seed_steps=100"),
    *("--device", "cpu", "--no-progress"),
]
"""test_loop.config() as a `harness run` command."""

FAKE_CLI = """
import sys
sys.path.insert(0, sys.argv[1])
from test_loop import FakeAgent, FakeEnv
from harness import loop
loop.train.__kwdefaults__.update(make_env_fn=FakeEnv, make_agent_fn=lambda *a: FakeAgent())
from harness.cli import main
sys.exit(main(sys.argv[2:]))
"""
"""The real `harness` command line, training test_loop's fake env and agent (in seconds)."""


class SmallDisk:
    """A folder that takes about `DISK` bytes (see the module's docstring)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        path.mkdir()
        self.mounted = False
        if hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("mount"):
            cmd = ["mount", "-t", "tmpfs", "-o", f"size={DISK}", "tmpfs", str(path)]
            self.mounted = subprocess.run(cmd, capture_output=True).returncode == 0
        self.limit = FILE_LIMIT
        self._lifted = False

    def _set_limit(self, size: int) -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(
            resource.RLIMIT_FSIZE, (size, resource.getrlimit(resource.RLIMIT_FSIZE)[1])
        )

    def preexec(self) -> None:
        """For a process the test starts: the size limit, unless the folder is a tmpfs."""
        if not self.mounted and not self._lifted:
            self._set_limit(self.limit)

    @contextlib.contextmanager
    def limited(self, size: int | None = None):
        """This process under the limit (`size` bytes: no room left, on a tmpfs too)."""
        filler = self.path / "filler"
        saved = resource.getrlimit(resource.RLIMIT_FSIZE), signal.getsignal(signal.SIGXFSZ)
        try:
            if self.mounted and size is not None:
                with open(filler, "wb") as f, contextlib.suppress(OSError):
                    while True:
                        f.write(b"\0" * 65536)
                        f.flush()
            elif not self.mounted:
                self._set_limit(self.limit if size is None else size)
            yield
        finally:
            resource.setrlimit(resource.RLIMIT_FSIZE, saved[0])
            signal.signal(signal.SIGXFSZ, saved[1])
            filler.unlink(missing_ok=True)

    def grow(self) -> None:
        if self.mounted:
            subprocess.run(["mount", "-o", "remount,size=64m", str(self.path)], check=True)
        self._lifted = True

    def read_only(self) -> None:
        if not self.mounted:
            pytest.skip("a read-only folder needs a tmpfs (as root, tests cannot chmod one)")
        subprocess.run(["mount", "-o", "remount,ro", str(self.path)], check=True)

    def close(self) -> None:
        if self.mounted and subprocess.run(["umount", str(self.path)]).returncode:
            subprocess.run(["umount", "-l", str(self.path)])


@pytest.fixture
def disk(tmp_path):
    small = SmallDisk(tmp_path / "disk")
    yield small
    small.close()


def fake_cli(*args: str, preexec=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", FAKE_CLI, str(ROOT / "tests"), *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=os.environ | {"MUJOCO_GL": "egl"},
        preexec_fn=preexec,
        timeout=300,
    )


def one_error_line(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if "error" in line.lower()]
    assert len(errors) == 1 and errors[0].startswith("harness: error: "), proc.stderr
    return errors[0]


def temporaries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*.tmp"))


@pytest.mark.parametrize(
    "out, named",
    [
        ("/proc/forbidden", "cannot create the folder /proc/forbidden/.harness"),
        ("{file}/sub", "cannot create the folder {file}/sub/.harness: Not a directory"),
        ("{file}", "--out {file}: is a file"),
    ],
)
def test_an_unwritable_out_is_one_line_and_exit_2(tmp_path, cli, out, named):
    file = tmp_path / "notes.txt"
    file.write_text("keep me")
    proc = cli(*COMMAND, "--out", out.format(file=file), timeout=120)
    assert named.format(file=file) in one_error_line(proc)
    assert proc.stdout == ""  # the one line is all the command says
    assert file.read_text() == "keep me" and sorted(os.listdir(tmp_path)) == ["notes.txt"]


@pytest.mark.parametrize(
    "command",
    [
        ("table", "--frames", "10"),
        ("compare",),
        ("plot", "--reps", "20"),
        ("stats", "--frames", "10", "--reps", "20"),
        ("report", "--frames", "10", "--reps", "20"),
    ],
)
def test_the_aggregation_commands_refuse_an_unwritable_out_in_one_line(tmp_path, capsys, command):
    results = tmp_path / "results"
    write_run(results, "drq", "dmc/cheetah-run", 0, {0: [1.0], 10: [2.0]})
    code = main([command[0], str(results), *command[1:], "--out", "/proc/forbidden"])
    err = capsys.readouterr().err
    assert code == 2
    (line,) = err.strip().splitlines()
    assert line.startswith("harness: error: cannot write /proc/forbidden/"), line


def test_a_full_disk_ends_the_run_in_one_line_and_loses_nothing(tmp_path, disk):
    reference = tmp_path / "reference"
    run(config(), reference, FakeAgent())
    out = disk.path / "out"
    proc = fake_cli(*COMMAND, "--out", str(out), preexec=disk.preexec)
    line = one_error_line(proc)
    folder = store.RunFolder(out / "drq" / "dmc" / "cartpole-swingup" / "seed_0")
    assert line.startswith(f"harness: error: cannot write {folder.checkpoint_file}: ")
    assert line.endswith(("No space left on device", "File too large"))
    # What was written before is intact; the failed write left no temporary file behind.
    assert temporaries(out) == []
    saved = folder.config()
    assert saved["format"] == store.FORMAT_VERSION and saved["train"]["frames"] == 4000
    assert rows(folder.eval_file) == rows(reference / "eval.csv")[:6]  # frames 0, 1000, 2000
    assert folder.load_checkpoint()["counters"]["frame"] == 2000
    status = folder.status()
    assert status["state"] == "failed" and str(folder.checkpoint_file) in status["error"]
    assert folder.job()["attempts"][-1]["outcome"] == "failed"
    # With room again, the same command resumes the run from its checkpoint.
    disk.grow()
    proc = fake_cli(*COMMAND, "--out", str(out), preexec=disk.preexec)
    assert proc.returncode == 0, proc.stderr
    assert "1 of 1 runs done, 0 failed" in proc.stdout
    assert rows(folder.eval_file) == rows(reference / "eval.csv")
    assert folder.job()["attempts"][-1]["resumed_from_frame"] == 2000


def test_a_failed_write_removes_its_temporary_and_keeps_the_old_file(disk):
    target = disk.path / "checkpoint.pt"
    store.atomic_write(target, b"old")
    big = torch.zeros(DISK // 2, dtype=torch.float32)  # 3 MB, past both limits
    with disk.limited():
        with pytest.raises(store.StoreWriteError, match=f"cannot write {target}: "):
            store.atomic_write(target, big.numpy().tobytes())
        with pytest.raises(store.StoreWriteError, match=f"cannot write {target}: "):
            store.RunFolder(disk.path).save_checkpoint({"big": big})
    assert target.read_bytes() == b"old" and temporaries(disk.path) == []


def test_the_failure_handler_does_not_fail_on_a_full_disk(disk):
    class FillsTheDisk(FakeAgent):
        """Crashes in the third episode with no room left for the failure's own files."""

        def update(self, replay, step):
            if step == 300:
                stack.enter_context(disk.limited(size=0))
            return super().update(replay, step)

    path = disk.path / "run"
    with contextlib.ExitStack() as stack:
        outcome, error = train_run(
            Run(config(), path),
            executor="inline",
            log=None,
            device="cpu",
            make_env_fn=FakeEnv,
            make_agent_fn=lambda *a: FillsTheDisk(fail_at=300),
        )
    assert (outcome, error) == ("failed", "RuntimeError: simulated crash")
    folder = store.RunFolder(path)
    assert folder.status()["state"] == "running"  # as it was: the failure could not be written
    assert not folder.error_file.exists() and temporaries(path) == []
    assert [int(r["frame"]) for r in rows(folder.eval_file)] == [0, 0, 1000, 1000, 2000, 2000]


def test_a_read_only_folder_is_one_line_and_left_as_it_was(tmp_path, disk, cli):
    if not disk.mounted:
        disk.read_only()  # skips: as root, only a read-only mount stops a write
    path = disk.path / "out" / "drq" / "dmc" / "cartpole-swingup" / "seed_0"
    with pytest.raises(RuntimeError, match="simulated crash"):
        run(config(), path, FakeAgent(fail_at=300))
    before = {p.name: p.read_bytes() for p in path.iterdir()}
    disk.read_only()
    proc = cli(*COMMAND, "--out", str(disk.path / "out"), timeout=120)
    assert "Read-only file system" in one_error_line(proc)
    folder = store.RunFolder(path)
    assert not folder.mark_failed("RuntimeError: late", None, "Traceback: late")
    with pytest.raises(store.StoreWriteError, match="status.json: Read-only file system"):
        folder.write_status({"state": "failed"})
    assert {p.name: p.read_bytes() for p in path.iterdir()} == before


def test_mark_failed_swallows_an_unwritable_folder(tmp_path):
    file = tmp_path / "notes.txt"
    file.write_text("keep me")
    folder = store.RunFolder(file / "run")
    assert folder.mark_failed("RuntimeError: boom", None, "Traceback: boom") is False
    assert folder.status() == {} and file.read_text() == "keep me"
