"""The executors' progress lines: the text of one run's line, the in-place redraw on a terminal,
the periodic plain lines elsewhere, the inline executor following its run (the local executor's
lines, from the real CLI: tests/test_runner_local.py)."""

import io
import re
import time

from test_loop import FakeAgent, FakeEnv, config

from harness.cli import main
from harness.executors.inline import run_inline
from harness.executors.progress import Progress, duration, line, lines
from harness.runner import Run
from harness.store import RunFolder, make_folder

TASK = "dmc/cartpole-swingup"
ERASE_2 = "\r\033[2A\033[J"
"""Back to the start of the two lines drawn last, and erase to the end of the screen."""


def folder(tmp_path, algo="drq", variant="", seed=0, frames=50000, status=None) -> RunFolder:
    run = RunFolder(tmp_path / (f"{algo}@{variant}" if variant else algo) / str(seed))
    make_folder(run.path)
    config = {"algo": algo, "variant": variant, "task": TASK, "seed": seed}
    run.write_config(config | {"train": {"frames": frames}})
    if status is not None:
        run.write_status(status)
    return run


def running(trained, fps, ret=None, done=0) -> dict:
    return {
        "state": "running",
        "frames_done": done,
        "frames_trained": trained,
        "fps": fps,
        "last_eval_return": ret,
    }


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_line_says_frames_speed_return_and_time_left(tmp_path):
    fast = folder(tmp_path, status=running(12000, 41.3, 187.34, done=10000))
    assert line(fast.record()) == (
        "drq dmc/cartpole-swingup seed 0  12000/50000 frames  41 frames/s  return 187.3  "
        "15m20s left"  # 38000 frames / 41.3 frames/s = 920 s
    )
    slow = folder(tmp_path, "smuco", "T=5", 1, status=running(2000, 2.5))
    assert line(slow.record()) == (
        "smuco@T=5 dmc/cartpole-swingup seed 1   2000/50000 frames  2.5 frames/s  5h20m left"
    )
    # Resumed, before its first episode in this process ended: no speed yet.
    resumed = folder(tmp_path, seed=2, status=running(10000, None, 150.0, done=10000))
    assert line(resumed.record()) == (
        "drq dmc/cartpole-swingup seed 2  10000/50000 frames  return 150.0  starting"
    )
    assert line(folder(tmp_path, seed=3).record()) == "drq dmc/cartpole-swingup seed 3  starting"
    done = folder(tmp_path, seed=4, frames=2000)
    done.write_status(running(2000, 300.0, 12.3, done=2000) | {"state": "done"})
    assert line(done.record()) == (
        "drq dmc/cartpole-swingup seed 4  2000/2000 frames  return 12.3  done"
    )
    assert [duration(s) for s in (42, 185, 7028)] == ["42s", "3m05s", "1h57m"]
    pretraining = folder(tmp_path, "pisac", seed=5, frames=100000)
    pretraining.write_status(running(2000, 280.0) | {"pretrain_done": 300, "pretrain_total": 1000})
    assert line(pretraining.record()) == (
        "pisac dmc/cartpole-swingup seed 5    2000/100000 frames  pretraining 300/1000 updates"
    )
    pretraining.write_status(running(3000, 25.0) | {"pretrain_done": 1000, "pretrain_total": 1000})
    assert line(pretraining.record()).endswith("3000/100000 frames  25 frames/s  1h04m left")


def test_lines_of_several_runs_line_up(tmp_path):
    a = folder(tmp_path, status=running(1000, 50.0))
    b = folder(tmp_path, "smuco", status=running(0, None))
    assert lines([a.record(), b.record()]) == [
        "drq dmc/cartpole-swingup seed 0     1000/50000 frames  50 frames/s  16m20s left",
        "smuco dmc/cartpole-swingup seed 0      0/50000 frames  starting",
    ]


def test_a_terminal_is_redrawn_in_place(tmp_path, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")
    monkeypatch.setenv("LINES", "24")
    a = folder(tmp_path, status=running(1000, 50.0))
    b = folder(tmp_path, "smuco", status=running(0, None))
    out = Terminal()
    progress = Progress(out, refresh=0.0)
    progress.show([a.path, b.path])
    first = out.getvalue()
    assert first == "\n".join(lines([a.record(), b.record()])) + "\n"  # no escape yet
    a.write_status(running(2000, 50.0))
    progress.show([a.path, b.path])
    redrawn = out.getvalue()[len(first) :]
    assert redrawn.startswith(ERASE_2)  # the two lines are replaced, not added below
    assert "2000/50000 frames" in redrawn and "1000/50000" not in redrawn
    # A message takes the lines' place, and they are drawn again below it at the next show,
    # however long the refresh interval: the run it announced may have ended.
    out = Terminal()
    progress = Progress(out, refresh=3600.0)
    progress.show([a.path, b.path])
    progress.show([a.path])  # not due
    mark = len(out.getvalue())
    progress.say("done: smuco dmc/cartpole-swingup seed 0")
    progress.show([a.path])
    assert out.getvalue()[mark:] == (
        ERASE_2 + "done: smuco dmc/cartpole-swingup seed 0\n" + line(a.record()) + "\n"
    )
    mark = len(out.getvalue())
    progress.close()
    progress.close()  # nothing left to take off
    assert out.getvalue()[mark:] == "\r\033[1A\033[J"
    # Lines are cut to the terminal's width and the run count to its height, so that none
    # wraps or scrolls away (which would leave it out of reach of the redraw).
    monkeypatch.setenv("COLUMNS", "40")
    monkeypatch.setenv("LINES", "4")
    more = [folder(tmp_path, seed=s, status=running(1000, 50.0)).path for s in range(5)]
    out = Terminal()
    Progress(out, refresh=0.0).show(more)
    shown = out.getvalue().splitlines()
    assert shown[-1] == "... and 4 more running" and len(shown) == 2
    assert all(len(s) <= 39 for s in shown)


def test_elsewhere_the_lines_are_printed_every_interval(tmp_path):
    run = folder(tmp_path, status=running(1000, 50.0))
    out = io.StringIO()
    progress = Progress(out, every=0.2)
    progress.show([run.path])
    assert out.getvalue() == ""  # not due yet
    time.sleep(0.25)
    progress.show([run.path])
    progress.show([run.path])  # not due again
    progress.say("a message")
    progress.close()
    assert out.getvalue() == line(run.record()) + "\na message\n"  # no escape codes
    quiet = io.StringIO()
    off = Progress(quiet, enabled=False, every=0.01)
    time.sleep(0.02)
    off.show([run.path])
    off.say("a message")
    assert quiet.getvalue() == "a message\n"


class SlowAgent(FakeAgent):
    def update(self, replay, step):
        time.sleep(0.002)
        return super().update(replay, step)


def test_the_inline_executor_follows_its_run(tmp_path):
    out = io.StringIO()
    counts = run_inline(
        [Run(config(2000), tmp_path)],
        Progress(out, every=0.05),
        device="cpu",
        make_env_fn=FakeEnv,
        make_agent_fn=lambda *a: SlowAgent(),
    )
    assert counts.done == 1
    text = out.getvalue().splitlines()
    assert text[0] == "[1/1] drq dmc/cartpole-swingup seed 0"
    assert any(
        re.fullmatch(r"drq dmc/cartpole-swingup seed 0  1000/2000 frames  \d+ frames/s.* left", t)
        for t in text
    ), text


def test_a_bad_interval_is_one_clear_line(tmp_path, capsys):
    argv = ["run", "--algo", "drq", "--task", TASK, "--progress-every", "0", "--out", str(tmp_path)]
    assert main(argv) == 2
    assert capsys.readouterr().err == (
        "harness: error: --progress-every 0: need a number of seconds > 0\n"
    )


def test_the_slurm_wait_shows_the_runs_whose_job_is_running(tmp_path, monkeypatch):
    from harness.executors import slurm
    from harness.executors.common import Counts
    from harness.runner import expand

    (run,) = expand(["drq"], [TASK], None, 1, "debug", tmp_path)
    saved = RunFolder(run.path)
    make_folder(saved.path)
    saved.write_config(run.config.to_dict())
    saved.write_status(running(1000, 50.0, 12.5, done=1000))
    saved.job_file.write_text('{"executor": "slurm", "job_id": "9_0", "attempts": []}')
    answers = iter([{"9_0": "PENDING"}, {"9_0": "RUNNING"}, {"9_0": "RUNNING"}])
    monkeypatch.setattr(slurm, "active_jobs", lambda: next(answers, {}))  # then it vanished
    out = io.StringIO()
    log = str(tmp_path / "9_0_0_log.out")
    slurm._wait({run.path: (run, "9_0", log)}, tmp_path, 0.1, Counts(), Progress(out, every=0.02))
    said = out.getvalue().splitlines()
    shown = "drq dmc/cartpole-swingup seed 0  1000/2000 frames  50 frames/s  return 12.5  20s left"
    first = said.index("job 9_0 running: drq dmc/cartpole-swingup seed 0")
    assert said[:first] == ["job 9_0 pending: drq dmc/cartpole-swingup seed 0"]  # none queued
    assert shown in said[first:] and said[-1].startswith("lost: drq dmc/cartpole-swingup seed 0")
