"""The training loop with a fake environment and a fake agent: counts, cadence, resume, schema."""

import csv
import json

import gymnasium as gym
import numpy as np
import pytest

from harness.config import resolve
from harness.loop import NonFiniteLoss, train
from tasks.rng import numpy_random_state, plain_random_state


class FakeEnv:
    """1000-frame episodes like DMC; observations carry the step count."""

    def __init__(self, cfg, seed):
        self.repeat = cfg.action_repeat
        size, stack = cfg.agent.render_size, cfg.agent.frame_stack
        self.observation_space = gym.spaces.Box(0, 255, (1, 3 * stack, size, size), np.uint8)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.rng = np.random.RandomState(seed)
        self.t = 0

    def get_rng_state(self):
        return plain_random_state(self.rng.get_state())

    def set_rng_state(self, state):
        self.rng.set_state(numpy_random_state(state))

    @property
    def last_frame(self):
        return np.full((1, 3, *self.observation_space.shape[-2:]), self.t % 256, np.uint8)

    def _obs(self):
        return np.repeat(self.last_frame, self.observation_space.shape[1] // 3, axis=1)

    def reset(self, seed=None):
        if seed is not None:
            self.rng.seed(seed % 2**32)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += self.repeat
        reward = float(self.rng.uniform()) + float(action[0])
        return self._obs(), reward, False, self.t >= 1000, {"discount": 1.0, "frames": self.t}

    def close(self):
        pass


class FakeAgent:
    metrics = ("loss", "seen_reward")

    def __init__(self, fail_at=None, nan_at=None):
        self.updates = 0
        self.fail_at, self.nan_at = fail_at, nan_at

    def act(self, obs, *, sample):
        return np.array([0.25 if sample else 0.0], np.float32)

    def update(self, replay, step):
        self.updates += 1
        if step == self.fail_at:
            raise RuntimeError("simulated crash")
        batch = replay.sample_transitions(4)
        loss = float("nan") if step == self.nan_at else 1.0 / step
        return {"loss": loss, "seen_reward": float(batch["reward"].mean())}

    def state_dict(self):
        return {"updates": self.updates}

    def load_state_dict(self, state):
        self.updates = state["updates"]


def config(frames=4000, every=1000, episodes=2):
    # cartpole-swingup: action repeat 8, so 125 agent steps per 1000-frame episode.
    return resolve(
        "drq",
        "dmc/cartpole-swingup",
        0,
        "debug",
        frames,
        {"eval_every_frames": str(every), "eval_episodes": str(episodes), "seed_steps": "100"},
    )


def run(cfg, path, agent):
    return train(
        cfg, path, device="cpu", progress=False, make_env_fn=FakeEnv, make_agent_fn=lambda *a: agent
    )


def run_as_executor(cfg, path, agent):
    """Trains through the executors' shared function, which records a failure."""
    from harness.executors.common import train_run
    from harness.runner import Run

    return train_run(
        Run(cfg, path),
        executor="inline",
        log=None,
        device="cpu",
        progress=False,
        make_env_fn=FakeEnv,
        make_agent_fn=lambda *a: agent,
    )


def rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_counts_cadence_and_schema(tmp_path):
    agent = FakeAgent()
    assert run(config(), tmp_path, agent) == "done"
    steps = 4000 // 8
    assert agent.updates == steps - 100  # one update per agent step after the seed steps
    evals = rows(tmp_path / "eval.csv")
    assert [(int(r["frame"]), int(r["episode"])) for r in evals] == [
        (f, k) for f in (0, 1000, 2000, 3000, 4000) for k in (0, 1)
    ]
    assert all(int(r["length"]) == 125 for r in evals)
    train_rows = rows(tmp_path / "train.csv")
    assert [int(r["frame"]) for r in train_rows] == [1000, 2000, 3000, 4000]
    assert {"loss", "seen_reward", "fps", "episode_return"} <= set(train_rows[0])
    status = json.loads((tmp_path / "status.json").read_text())
    assert status["state"] == "done" and status["frames_done"] == 4000 and status["error"] is None
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["algo"] == "drq" and saved["task"] == "dmc/cartpole-swingup" and saved["seed"] == 0
    assert saved["train"]["frames"] == 4000 and saved["train"]["action_repeat"] == 8
    assert saved["agent"]["seed_steps"] == 100 and "torch" in saved["versions"]
    assert {"git_commit", "device", "return_range"} <= set(saved)
    # Finished: a second call skips it and changes nothing.
    before = (tmp_path / "eval.csv").read_bytes()
    assert run(config(), tmp_path, FakeAgent()) == "done"
    assert (tmp_path / "eval.csv").read_bytes() == before


def test_final_evaluation_when_budget_is_off_the_grid(tmp_path):
    run(config(frames=3000, every=2000, episodes=1), tmp_path, FakeAgent())
    assert [int(r["frame"]) for r in rows(tmp_path / "eval.csv")] == [0, 2000, 3000]


def test_resume_after_a_crash_repeats_and_loses_nothing(tmp_path):
    reference = tmp_path / "reference"
    run(config(), reference, FakeAgent())
    crashed = tmp_path / "crashed"
    with pytest.raises(RuntimeError, match="simulated crash"):
        run(config(), crashed, FakeAgent(fail_at=300))  # in the third episode
    assert json.loads((crashed / "status.json").read_text())["state"] == "running"
    assert [int(r["frame"]) for r in rows(crashed / "eval.csv")] == [0, 0, 1000, 1000, 2000, 2000]
    resumed = FakeAgent()
    run(config(), crashed, resumed)
    assert resumed.updates == 4000 // 8 - 100  # the agent's own state came back from the checkpoint
    assert rows(crashed / "eval.csv") == rows(reference / "eval.csv")
    keep = ("frame", "step", "episode", "episode_return", "loss", "seen_reward")
    project = lambda rs: [{k: r[k] for k in keep} for r in rs]  # noqa: E731
    assert project(rows(crashed / "train.csv")) == project(rows(reference / "train.csv"))


def test_non_finite_loss_fails_the_run_with_its_step(tmp_path):
    with pytest.raises(NonFiniteLoss):
        run(config(), tmp_path / "direct", FakeAgent(nan_at=222))
    outcome, error = run_as_executor(config(), tmp_path / "run", FakeAgent(nan_at=222))
    assert outcome == "failed" and error.startswith("NonFiniteLoss")
    status = json.loads((tmp_path / "run" / "status.json").read_text())
    assert status["state"] == "failed" and status["frames_done"] == 1000
    assert "loss=nan at step 222" in status["error"]
    assert "NonFiniteLoss" in (tmp_path / "run" / "error.log").read_text()


def test_tensorboard_logs_on_request(tmp_path):
    train(
        config(frames=2000),
        tmp_path,
        device="cpu",
        progress=False,
        tensorboard=True,
        make_env_fn=FakeEnv,
        make_agent_fn=lambda *a: FakeAgent(),
    )
    events = list((tmp_path / "tensorboard").glob("events.out.tfevents.*"))
    assert events and events[0].stat().st_size > 0
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(tmp_path / "tensorboard"))
    acc.Reload()
    assert [e.step for e in acc.Scalars("eval/return")] == [0, 1000, 2000]
    assert "train/loss" in acc.Tags()["scalars"]


def test_a_locked_run_folder_is_refused(tmp_path):
    from harness.store import RunBusy, RunLock

    with RunLock(tmp_path), pytest.raises(RunBusy, match="another process"):
        run(config(), tmp_path, FakeAgent())
    assert not (tmp_path / "eval.csv").exists()
