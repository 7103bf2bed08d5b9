"""The training loop with a fake environment and a fake agent: counts, cadence, resume, schema."""

import csv
import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from harness.config import resolve
from harness.loop import NonFiniteLoss, StopRequest, default_agent_factory, train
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

    def get_state(self):
        return {"t": self.t}

    def set_state(self, state):
        self.t = state["t"]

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
    return train(cfg, path, device="cpu", make_env_fn=FakeEnv, make_agent_fn=lambda *a: agent)


def run_as_executor(cfg, path, agent):
    """Trains through the executors' shared function, which records a failure."""
    from harness.executors.common import train_run
    from harness.runner import Run

    return train_run(
        Run(cfg, path),
        executor="inline",
        log=None,
        device="cpu",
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


class SuccessEnv(FakeEnv):
    """A FakeEnv that reports `success` at every step, as SAPIEN's will: by evaluation episode
    k (its reset seed is frame + k here), never (k = 0), on frames 400-599 (k = 1), from frame
    800 to the end (k = 2)."""

    def reset(self, seed=None):
        self.kind = (seed or 0) % 10
        return super().reset(seed)

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        t = self.t
        success = (False, 400 <= t < 600, t >= 800)[self.kind % 3]
        return obs, reward, terminated, truncated, info | {"success": success}


def success_cells(path):
    return [(r["episode"], r["success_once"], r["success_at_end"]) for r in rows(path)]


def test_evaluation_rows_carry_success_where_the_env_reports_it(tmp_path):
    cfg = config(frames=2000, episodes=3)
    go = dict(device="cpu", make_env_fn=SuccessEnv)
    assert train(cfg, tmp_path / "sapien", make_agent_fn=lambda *a: FakeAgent(), **go) == "done"
    per_evaluation = [("0", "0", "0"), ("1", "1", "0"), ("2", "1", "1")]
    assert success_cells(tmp_path / "sapien" / "eval.csv") == per_evaluation * 3
    run(cfg, tmp_path / "dmc", FakeAgent())  # reports no success: both cells empty
    assert success_cells(tmp_path / "dmc" / "eval.csv") == [(k, "", "") for k in "012"] * 3
    header = (tmp_path / "dmc" / "eval.csv").read_text().splitlines()[0]
    assert header == "frame,episode,return,length,success_once,success_at_end"
    # The cells come back from the checkpoint with the rows on resume.
    crashed = tmp_path / "crashed"
    with pytest.raises(RuntimeError, match="simulated crash"):
        train(cfg, crashed, make_agent_fn=lambda *a: FakeAgent(fail_at=200), **go)
    assert train(cfg, crashed, make_agent_fn=lambda *a: FakeAgent(), **go) == "done"
    assert rows(crashed / "eval.csv") == rows(tmp_path / "sapien" / "eval.csv")


def test_final_evaluation_when_budget_is_off_the_grid(tmp_path):
    run(config(frames=3000, every=2000, episodes=1), tmp_path, FakeAgent())
    assert [int(r["frame"]) for r in rows(tmp_path / "eval.csv")] == [0, 2000, 3000]


def test_status_has_the_frames_trained_at_each_episode_end(tmp_path):
    """What the executors' progress lines read: frames trained and frames/s after every
    episode, while frames_done stays the checkpoint's frame (where a resume starts)."""
    seen = []

    class Watcher(FakeAgent):
        def update(self, replay, step):
            if step % 125 == 1:  # the first step of an episode (125 steps each)
                seen.append(json.loads((tmp_path / "status.json").read_text()))
            return super().update(replay, step)

    run(config(frames=3000, every=2000), tmp_path, Watcher())
    assert [(s["frames_done"], s["frames_trained"]) for s in seen] == [(0, 1000), (2000, 2000)]
    assert all(s["state"] == "running" and s["fps"] > 0 for s in seen)
    final = json.loads((tmp_path / "status.json").read_text())
    assert (final["state"], final["frames_done"], final["frames_trained"]) == ("done", 3000, 3000)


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


def test_a_resumed_run_keeps_the_evaluation_logged_at_its_checkpoint(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    def go(agent):
        train(
            config(),
            tmp_path,
            device="cpu",
            tensorboard=True,
            make_env_fn=FakeEnv,
            make_agent_fn=lambda *a: agent,
        )

    with pytest.raises(RuntimeError, match="simulated crash"):
        go(FakeAgent(fail_at=300))  # in the third episode, after the checkpoint at 2000
    go(FakeAgent())
    acc = EventAccumulator(str(tmp_path / "tensorboard"))
    acc.Reload()
    # The evaluation at 2000 was logged before the checkpoint the run resumed from: it stays,
    # once; the crashed episode's train scalars past 2000 are purged and logged again.
    assert [e.step for e in acc.Scalars("eval/return")] == [0, 1000, 2000, 3000, 4000]
    assert [e.step for e in acc.Scalars("train/loss")] == [1000, 2000, 3000, 4000]


def test_a_locked_run_folder_is_refused(tmp_path):
    from harness.store import RunBusy, RunLock

    with RunLock(tmp_path), pytest.raises(RunBusy, match="another process"):
        run(config(), tmp_path, FakeAgent())
    assert not (tmp_path / "eval.csv").exists()


# -- a stop request (the Slurm executor's preemption signal) and the run resumed after it

CURVE = ("frame", "step", "episode", "episode_return", "loss", "seen_reward")
"""train.csv's columns that do not depend on the wall clock (fps does)."""


def train_curve(path):
    return [{k: r[k] for k in CURVE if k in r} for r in rows(path / "train.csv")]


class StoppingEnv(FakeEnv):
    """A FakeEnv that makes the stop request inside its `at`-th step, as a signal would."""

    def __init__(self, cfg, seed, stop, at):
        super().__init__(cfg, seed)
        self.stop, self.at, self.steps = stop, at, 0

    def step(self, action):
        self.steps += 1
        if self.steps == self.at:
            self.stop.set()
        return super().step(action)


@pytest.mark.parametrize(
    "train_step, eval_step, frame",
    [
        (37, None, 296),  # in the seed steps of the first episode
        (333, None, 2664),  # in the third episode, among the updates
        (250, None, 2000),  # in the second episode's last step: saved after the evaluation
        (None, 300, 1000),  # in the evaluation at frame 1000: it finishes and is saved
    ],
)
def test_a_stop_request_saves_at_the_next_step_and_the_resumed_run_is_identical(
    tmp_path, train_step, eval_step, frame
):
    reference = tmp_path / "reference"
    run(config(), reference, FakeAgent())
    stop = StopRequest()

    def make_env(cfg, seed):
        return StoppingEnv(cfg, seed, stop, train_step if seed == cfg.seed else eval_step)

    stopped = tmp_path / "stopped"
    result = train(
        config(),
        stopped,
        device="cpu",
        make_env_fn=make_env,
        make_agent_fn=lambda *a: FakeAgent(),
        stop=stop,
    )
    assert result == "stopped"
    assert 0 <= frame - stop.frame <= 8  # at most the agent step (8 frames) it interrupted
    ckpt = torch.load(stopped / "checkpoint.pt", weights_only=True)
    assert ckpt["counters"]["frame"] == frame
    assert (ckpt["episode"] is None) == (frame % 1000 == 0)  # an episode in progress is kept
    status = json.loads((stopped / "status.json").read_text())
    assert status["state"] == "running" and status["frames_done"] == frame
    written = rows(stopped / "train.csv") if (stopped / "train.csv").exists() else []
    assert len(written) == frame // 1000  # whole episodes only

    resumed = FakeAgent()
    assert run(config(), stopped, resumed) == "done"
    assert resumed.updates == 4000 // 8 - 100
    assert rows(stopped / "eval.csv") == rows(reference / "eval.csv")
    assert train_curve(stopped) == train_curve(reference)


def test_a_real_dmc_run_stopped_mid_episode_resumes_it_exactly(tmp_path):
    # The debug preset with episodes of 10 agent steps (action repeat 100): seconds a run.
    sets = {"action_repeat": "100", "seed_steps": "4", "eval_every_frames": "1000"}
    cfg = resolve("drq", "dmc/cartpole-swingup", 0, "debug", 2000, sets)
    stop = StopRequest()

    def stopping_agent(*args):
        agent = default_agent_factory(*args)
        update = agent.update

        def update_then_stop(replay, step):
            if step == 15:  # the middle of the second episode
                stop.set()
            return update(replay, step)

        agent.update = update_then_stop
        return agent

    threads = torch.get_num_threads()
    cpu = dict(device="cpu", threads=1)
    try:
        train(cfg, tmp_path / "reference", **cpu)
        stopped = tmp_path / "stopped"
        assert train(cfg, stopped, make_agent_fn=stopping_agent, stop=stop, **cpu) == "stopped"
        ckpt = torch.load(stopped / "checkpoint.pt", weights_only=True)
        assert ckpt["counters"]["step"] == 15 and stop.frame == 1500
        assert ckpt["episode"]["env"]["frames"] == 500 and ckpt["episode"]["start_frame"] == 1000
        assert ckpt["replay"]["open"] and len(ckpt["replay"]["episodes"]) == 2
        assert train(cfg, stopped, **cpu) == "done"
    finally:
        torch.set_num_threads(threads)
    assert rows(stopped / "eval.csv") == rows(tmp_path / "reference" / "eval.csv")
    assert train_curve(stopped) == train_curve(tmp_path / "reference")
