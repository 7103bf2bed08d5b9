"""The SAPIEN basic manipulation task, with real rendering (Vulkan: a GPU or Mesa's lavapipe).

Nothing here skips: where SAPIEN cannot render, every test fails, the first one saying why.
"""

import csv
import functools
import importlib.util
import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import sapien
import torch
from conftest import ROOT
from gymnasium.utils.env_checker import check_env

from harness.config import resolve
from harness.loop import StopRequest, _arrays, _plain, default_agent_factory, train
from tasks import PAPER_TASKS, SUITES, TASKS, make_env
from tasks.sapien import CAMERA_POSES, CAMERAS, camera_pose

SETTINGS = ("uh", "ud", "hd", "uhd")
GOAL_SEEDS = (0, 3, 4)
"""Seeds whose first frame shows the goal in every camera (the hand hides it in some others'
u or d views at the first frame: docs/sapien.md)."""


def task(setting: str) -> str:
    return f"sapien/basic_manipulation-{setting}"


def make(setting="uhd", seed=0, size=32, stack=2):
    return make_env(task(setting), seed=seed, render_size=size, frame_stack=stack)


def actions(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, (n, 8)).astype(np.float32)


def green(view: np.ndarray) -> int:
    """Pixels of the goal's colour (pure green, shaded) in one (3, H, W) frame."""
    r, g, b = view.astype(int)
    return int(((g > 100) & (r < g // 2) & (b < g // 2)).sum())


@pytest.fixture(scope="module", autouse=True)
def uhd():
    """One environment alive for the whole module: SAPIEN sets its renderer up (about 20 s with
    lavapipe) when the first environment of a process is made, and again once all are gone."""
    try:
        sapien.render.RenderSystem()
    except RuntimeError as err:
        pytest.fail(f"SAPIEN cannot render here ({err}): run scripts/setup.sh", pytrace=False)
    env = make("uhd", size=64, stack=1)
    yield env
    env.close()


def test_the_task_table_has_the_four_view_settings():
    assert SUITES["sapien"] == tuple(task(s) for s in SETTINGS)
    assert PAPER_TASKS[8:] == SUITES["sapien"]
    for setting in SETTINGS:
        spec = TASKS[task(setting)]
        assert spec.suite == "sapien" and spec.action_repeat == 1
        assert spec.return_range == (0.0, 500.0) and spec.episode_frames == 100
        assert spec.cameras == tuple(setting)
    assert CAMERAS == ("u", "h", "d")


def test_gymnasium_check_env_passes():
    check_env(make("uhd"), skip_render_check=True)


def test_each_setting_yields_exactly_its_cameras_in_order(uhd):
    obs, _ = uhd.reset(seed=7)
    views = dict(zip(CAMERAS, obs))
    # The three cameras see one state three ways.
    assert not np.array_equal(views["u"], views["h"])
    assert not np.array_equal(views["u"], views["d"])
    assert not np.array_equal(views["h"], views["d"])
    for setting in ("uh", "ud", "hd"):
        env = make(setting, size=64, stack=1)
        assert env.cameras == tuple(setting)
        obs, _ = env.reset(seed=7)
        assert obs.shape == (len(setting), 3, 64, 64) == env.observation_space.shape
        for view, uid in zip(obs, setting):
            np.testing.assert_array_equal(view, views[uid], err_msg=f"{setting}: camera {uid}")
        env.close()


@pytest.mark.parametrize("uid", CAMERAS)
def test_camera_rotations_are_orthonormal_and_look_at_their_targets(uid):
    rotation = camera_pose(uid).to_transformation_matrix()[:3, :3]
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-6)
    assert np.linalg.det(rotation) == pytest.approx(1.0, abs=1e-6)
    eye, target, _ = (np.array(v) for v in CAMERA_POSES[uid])
    # SAPIEN cameras look along their x axis.
    forward = (target - eye) / np.linalg.norm(target - eye)
    np.testing.assert_allclose(rotation[:, 0], forward, atol=1e-6)
    np.testing.assert_allclose(camera_pose(uid).p, eye, atol=1e-6)


def test_observation_layout_and_frame_stack():
    env = make("uh", stack=3)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (2, 9, 32, 32) and obs.dtype == np.uint8
    np.testing.assert_array_equal(obs[:, 0:3], obs[:, 6:9])  # the first frame, three times
    first = obs[:, 6:9].copy()
    obs, *_ = env.step(actions(1)[0])
    np.testing.assert_array_equal(obs[:, 3:6], first)
    np.testing.assert_array_equal(obs[:, 6:9], env.last_frame)
    assert not np.array_equal(obs[:, 6:9], first)
    assert env.action_space.shape == (8,)
    with pytest.raises(ValueError, match="action shape"):
        env.step(np.zeros(7, dtype=np.float32))


def test_seeds_alone_decide_the_episodes():
    a, b = make(seed=5), make(seed=5)
    first, _ = a.reset()
    # The agent's use of torch's global generator changes nothing: the cube and goal are drawn
    # from the episode's seed, which the wrapper's own generator gives.
    torch.manual_seed(123)
    torch.rand(100)
    np.testing.assert_array_equal(b.reset()[0], first)
    np.testing.assert_array_equal(a.reset(seed=5)[0], first)  # reset(seed) reseeds the wrapper
    assert not np.array_equal(a.reset(seed=6)[0], first)
    # The next episode of one seed is another episode.
    assert not np.array_equal(b.reset()[0], first)
    for env in (a, b):
        env.close()


def test_an_episode_is_100_steps_and_success_does_not_end_it():
    env = make("uh", size=16, stack=1)
    env.reset(seed=2)
    for t, action in enumerate(actions(100)):
        _, reward, terminated, truncated, info = env.step(action)
        assert 0.0 <= reward <= 5.0
        assert info["discount"] == 1.0 and info["frames"] == t + 1
        assert type(info["success"]) is bool
        assert not terminated and truncated == (t == 99), t


def test_a_solved_state_is_a_success_worth_5():
    env = make("uh", size=16, stack=1)
    env.reset(seed=3)
    scene = env.maniskill
    # The cube resting at the goal, the arm holding still (a zero arm action keeps its joints).
    scene.goal_site.set_pose(scene.cube.pose)
    _, reward, terminated, truncated, info = env.step(np.zeros(8, dtype=np.float32))
    assert info["success"] is True and reward == 5.0
    assert not terminated and not truncated
    # Away from it, no success, and less.
    env.reset(seed=3)
    _, reward, *_, info = env.step(np.zeros(8, dtype=np.float32))
    assert info["success"] is False and reward < 5.0


def test_the_scripted_policy_solves_the_task(monkeypatch):
    # experiments/ is scripts, not a package: load the ceiling's script by its path (it imports
    # random_policy.py beside it).
    monkeypatch.syspath_prepend(str(ROOT / "experiments"))
    path = ROOT / "experiments" / "scripted_policy.py"
    spec = importlib.util.spec_from_file_location("scripted_policy", path)
    scripted = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(scripted)
    env = make("uh", size=16, stack=1)
    for seed in (0, 1):
        total, success = scripted.episode(env, seed)
        # Solved by the last step and held there (the random floor's mean is 20.8, the
        # script's lowest of seeds 0-19 372.6: docs/sapien.md).
        assert len(success) == 100 and success[-1], (seed, success)
        assert total > 300.0, (seed, total)
    env.close()


@pytest.mark.parametrize("seed", GOAL_SEEDS)
def test_the_goal_is_visible_in_every_camera(uhd, seed):
    obs, _ = uhd.reset(seed=seed)
    assert all(green(view) > 0 for view in obs), [green(v) for v in obs]
    # The colour is the goal's: with the goal moved out of sight, no camera shows it.
    scene = uhd.maniskill
    scene.goal_site.set_pose(sapien.Pose(p=[5.0, 5.0, 5.0]))
    images = scene.get_obs()["sensor_data"]
    assert all(green(images[uid]["rgb"][0].numpy().transpose(2, 0, 1)) == 0 for uid in CAMERAS)


def test_a_checkpoint_mid_episode_continues_exactly(tmp_path):
    steps = actions(40, seed=1)
    env = make(seed=4)
    env.reset()
    for action in steps[:20]:
        env.step(action)
    path = tmp_path / "env.pt"
    torch.save({"env": _plain(env.get_state()), "rng": env.get_rng_state()}, path)
    ahead = [env.step(action) for action in steps[20:]]
    next_episode = env.reset()[0]
    # Another environment of the task, with another history, resumed from the checkpoint.
    other = make(seed=9)
    other.reset()
    for action in steps[:7]:
        other.step(-action)
    saved = torch.load(path, weights_only=True)
    other.set_state(_arrays(saved["env"]))
    other.set_rng_state(saved["rng"])
    for t, (action, want) in enumerate(zip(steps[20:], ahead)):
        got = other.step(action)
        np.testing.assert_array_equal(got[0], want[0], err_msg=f"step {20 + t}")
        assert got[1:] == want[1:], f"step {20 + t}"
    np.testing.assert_array_equal(other.reset()[0], next_episode)


def eval_rows(run):
    with open(run / "eval.csv") as f:
        return list(csv.DictReader(f))


def test_a_run_stopped_mid_episode_resumes_as_if_never_stopped(tmp_path):
    # A stop request (what the Slurm executor makes of a preemption) at step 60, after the 50
    # seed steps: the checkpoint keeps the open episode, which a fresh environment resumes.
    cfg = resolve("drq", task("uh"), 0, "debug", 100, {"eval_every_frames": "100"})
    cpu = dict(device="cpu", threads=1)
    assert train(cfg, tmp_path / "reference", **cpu) == "done"
    stop = StopRequest()

    def stopping_agent(*args):
        agent = default_agent_factory(*args)
        update = agent.update

        def update_then_stop(replay, step):
            if step == 60:
                stop.set()
            return update(replay, step)

        agent.update = update_then_stop
        return agent

    stopped = tmp_path / "stopped"
    assert train(cfg, stopped, make_agent_fn=stopping_agent, stop=stop, **cpu) == "stopped"
    episode = torch.load(stopped / "checkpoint.pt", weights_only=True)["episode"]
    assert episode["env"]["frames"] == 60 and episode["env"]["actions"].shape == (60, 8)
    assert train(cfg, stopped, **cpu) == "done"
    assert eval_rows(stopped) == eval_rows(tmp_path / "reference")


@pytest.mark.parametrize(
    ("algos", "setting"), [("drq,smuco", "uhd"), ("rad", "uh")], ids=["drq-smuco-uhd", "rad-uh"]
)
def test_debug_runs_through_the_cli(cli, tmp_path, algos, setting):
    # One training episode (50 seed steps, then 50 updates) between two evaluations.
    sets = ("--set", "eval_every_frames=100")
    cli(*("run", "--algo", algos, "--task", task(setting), "--preset", "debug", "--frames", "100"),
        *sets, "--out", str(tmp_path), "--threads", "1", "--no-progress", check=True)  # fmt: skip
    for algo in algos.split(","):
        run = tmp_path / algo / "sapien" / f"basic_manipulation-{setting}" / "seed_0"
        rows = eval_rows(run)
        assert [(r["frame"], r["episode"], r["length"]) for r in rows] == [
            ("0", "0", "100"),
            ("100", "0", "100"),
        ]
        assert all(0.0 <= float(r["return"]) <= 500.0 for r in rows)
        assert json.loads((run / "status.json").read_text())["state"] == "done"


def _cli_run(out, *extra: str) -> list[str]:
    # DrQ on uh for 200 frames, evaluated every 100: checkpoints at frames 0, 100 and 200.
    return [sys.executable, "-m", "harness.cli", "run", "--algo", "drq", "--task", task("uh"),
            "--preset", "debug", "--frames", "200", "--set", "eval_every_frames=100",
            "--out", str(out), "--threads", "1", "--no-progress", *extra]  # fmt: skip


def _wait_for(predicate, proc, timeout: float = 300.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert proc.poll() is None, "the run ended before it could be killed"
        assert time.monotonic() < deadline, "the run did not get there in time"
        time.sleep(0.05)


def test_kill_9_then_resume_reproduces_the_run(tmp_path):
    start = functools.partial(
        subprocess.Popen, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    reference = start(_cli_run(tmp_path / "reference"))
    assert reference.wait(timeout=600) == 0
    run = tmp_path / "killed" / "drq" / "sapien" / "basic_manipulation-uh" / "seed_0"
    # Kill 1: in the first training episode, after the frame-0 checkpoint.
    proc = start(_cli_run(tmp_path / "killed"))
    _wait_for(lambda: (run / "checkpoint.pt").exists(), proc)
    time.sleep(2.0)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    # Kill 2: once the second evaluation is written.
    proc = start(_cli_run(tmp_path / "killed"))
    _wait_for(lambda: (run / "eval.csv").exists() and len(eval_rows(run)) >= 2, proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert json.loads((run / "status.json").read_text())["state"] == "running"
    # Resumed, every evaluation appears once, with the uninterrupted run's returns and success.
    assert start(_cli_run(tmp_path / "killed")).wait(timeout=600) == 0
    ref = tmp_path / "reference" / "drq" / "sapien" / "basic_manipulation-uh" / "seed_0"
    assert [r["frame"] for r in eval_rows(run)] == ["0", "100", "200"]
    assert eval_rows(run) == eval_rows(ref)
    assert json.loads((run / "status.json").read_text())["state"] == "done"
