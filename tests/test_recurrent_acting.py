"""The loop's recurrent acting (`recurrent = True`: SLAC, later DRIBO and DreamerV2) with the
fake environment of test_loop and a small recurrent agent: its calls, evaluations that leave
training unchanged, stops deferred to an episode's end, and the seed phase rounded up to one."""

import json

import numpy as np
import pytest
import torch
from test_loop import FakeAgent, FakeEnv, StoppingEnv, rows, train_curve
from test_pretrain_phase import PretrainConfig

from algorithms import ALGORITHMS, AlgorithmEntry, drq
from harness.config import resolve
from harness.loop import StopRequest, train

TASK = "dmc/cartpole-swingup"  # action repeat 8: 125 agent steps per 1000-frame episode
STEPS = 125
PRETRAINER = "recurrent_pretrainer"


class RecurrentAgent:
    """A recurrent agent whose action depends on its episode's last 8 observations and 7
    actions (forgotten at `first`), on what its updates and pretraining learned (`bias`), and
    on torch's RNG when it samples; with `eval_draws` it draws from torch's RNG when it
    evaluates too (as a filter over a latent state may). It logs what the loop calls, in the
    `log` it shares with the environments."""

    recurrent = True
    metrics = ("loss", "seen_reward")

    def __init__(self, log=None, eval_draws=False, hook=None, fail_at=None):
        self.log = [] if log is None else log
        self.eval_draws, self.hook, self.fail_at = eval_draws, hook, fail_at
        self.seen: list[int] = []
        self.done: list[float] = []
        self.bias, self.updates = 0.0, 0

    def act(self, obs, *, sample, first, prev_action):
        assert prev_action.dtype == np.float32 and prev_action.shape == (1,)
        if first:
            self.seen, self.done = [], []
        else:
            self.done = [*self.done, float(prev_action[0])][-7:]
        self.seen = [*self.seen, int(obs[0, 0, 0, 0])][-8:]
        mean = np.tanh(self.bias + 0.3 * sum(self.done) - 0.002 * sum(self.seen))
        noise = 0.0
        if sample:
            noise = 0.2 * torch.randn(()).item()
        elif self.eval_draws:
            noise = 0.05 * torch.rand(()).item()
        action = np.clip(np.array([mean + noise], np.float32), -1.0, 1.0)
        self.log.append(("act", sample, first, float(prev_action[0]), float(action[0])))
        return action

    def update(self, replay, step):
        self.log.append(("update", step))
        self.updates += 1
        if step == self.fail_at:
            raise RuntimeError("simulated crash")
        batch = replay.sample_transitions(4)
        self.bias += 1e-3 * torch.rand(()).item()
        return {"loss": 1.0 / step, "seen_reward": float(batch["reward"].mean())}

    def pretrain(self, replay, i):
        self.log.append(("pretrain", i, replay.num_transitions))
        if self.hook is not None:
            self.hook(i)
        batch = replay.sample_transitions(4)
        self.bias += 1e-3 * float(batch["reward"].mean()) + 1e-4 * torch.rand(()).item()
        return {"model_loss": 1.0 / (i + 1)}

    def features(self, obs):
        return torch.zeros(len(obs), 1)

    def state_dict(self):
        return {"bias": self.bias, "updates": self.updates}

    def load_state_dict(self, state):
        self.bias, self.updates = state["bias"], state["updates"]


class LoggingEnv(StoppingEnv):
    """A FakeEnv that logs its resets and the actions it executes in the agent's log, and can
    make a stop request inside its `at`-th step."""

    def __init__(self, cfg, seed, log, stop=None, at=None):
        super().__init__(cfg, seed, stop, at)
        self.log, self.name = log, "train" if seed == cfg.seed else "eval"

    def reset(self, seed=None):
        self.log.append(("reset", self.name))
        return super().reset(seed)

    def step(self, action):
        self.log.append(("step", self.name, float(action[0])))
        return super().step(action)


def config(frames=4000, every=1000, episodes=2, seed_steps=100, pretrain=None):
    sets = {
        "eval_every_frames": str(every),
        "eval_episodes": str(episodes),
        "seed_steps": str(seed_steps),
    }
    if pretrain is None:
        return resolve("drq", TASK, 0, "debug", frames, sets)
    return resolve(PRETRAINER, TASK, 0, "debug", frames, sets | {"pretrain_updates": str(pretrain)})


def run(cfg, path, agent, stop=None, train_at=None, eval_at=None):
    def make_env(cfg, seed):
        at = train_at if seed == cfg.seed else eval_at
        return LoggingEnv(cfg, seed, getattr(agent, "log", []), stop or StopRequest(), at)

    return train(
        cfg, path, device="cpu", make_env_fn=make_env, make_agent_fn=lambda *a: agent, stop=stop
    )


def steps(log):
    """Checks the calls of `log` against the interface, and returns each executed step as
    (env, what act returned, the action executed): every step follows one act call for its
    environment (sample=True: training, sample=False: evaluation) with nothing between them;
    `first` exactly at the first call after a reset, with prev_action zeros; prev_action
    otherwise the action that environment executed last."""
    expected = {"train": None, "eval": None}  # (first, prev_action) of the next act call
    pending, out = None, []
    for entry in log:
        if entry[0] == "reset":
            assert pending is None
            expected[entry[1]] = (True, 0.0)
        elif entry[0] == "act":
            _, sample, first, prev_action, action = entry
            name = "train" if sample else "eval"
            assert pending is None and (first, prev_action) == expected[name], entry
            pending = (name, action)
        elif entry[0] == "step":
            _, name, executed = entry
            assert pending is not None and pending[0] == name, entry
            out.append((name, pending[1], executed))
            expected[name] = (False, executed)
            pending = None
        else:
            assert pending is None, entry  # updates and pretraining fall between steps
    return out


def seed_actions(cfg, n):
    """The loop's first n uniform random actions (its action RNG, seeded seed + 1)."""
    rng = np.random.default_rng(cfg.seed + 1)
    return [float(rng.uniform(-1.0, 1.0, 1).astype(np.float32)[0]) for _ in range(n)]


def training(log):
    """What the log holds of training alone: its act calls, executed actions and updates."""
    return [
        e
        for e in log
        if (e[0] == "act" and e[1])
        or (e[0] in ("step", "reset") and e[1] == "train")
        or e[0] in ("update", "pretrain")
    ]


def test_act_is_called_at_every_step_with_first_and_the_executed_previous_action(tmp_path):
    cfg = config()  # seed_steps 100: the seed phase is the first episode, 125 steps
    agent = RecurrentAgent()
    assert run(cfg, tmp_path, agent) == "done"
    log = agent.log
    done = steps(log)
    train_steps = [s for s in done if s[0] == "train"]
    assert len(train_steps) == 4000 // 8  # one act call per training step, seed steps included
    assert log.count(("reset", "train")) == 4 and log.count(("reset", "eval")) == 5 * 2
    acts = [e for e in log if e[0] == "act"]
    assert sum(e[2] for e in acts if e[1]) == 4 and sum(e[2] for e in acts if not e[1]) == 10
    assert sum(1 for s in done if s[0] == "eval") == 5 * 2 * STEPS
    # The seed steps execute the loop's random actions, not what act returned; then the agent's.
    assert [s[2] for s in train_steps[:STEPS]] == seed_actions(cfg, STEPS)
    assert all(s[1] != s[2] for s in train_steps[:STEPS])
    assert all(s[1] == s[2] for s in train_steps[STEPS:])
    assert all(s[1] == s[2] for s in done if s[0] == "eval")
    # Updates start with the episode after the seed phase.
    updates = [e[1] for e in log if e[0] == "update"]
    assert updates == list(range(STEPS + 1, 4000 // 8 + 1))
    assert len(rows(tmp_path / "train.csv")) == 4


def test_a_non_recurrent_agent_is_called_as_before(tmp_path):
    class Plain(FakeAgent):
        recurrent = False

    for k, agent in enumerate((FakeAgent(), Plain())):  # act(obs, sample=...) only
        assert run(config(), tmp_path / str(k), agent) == "done"
        assert agent.updates == 4000 // 8 - 100  # the seed phase is not rounded
    assert train_curve(tmp_path / "0") == train_curve(tmp_path / "1")


@pytest.mark.parametrize("eval_draws", [False, True])
def test_evaluations_leave_training_unchanged(tmp_path, eval_draws):
    probe = RecurrentAgent(eval_draws=eval_draws)
    state = torch.get_rng_state()
    probe.act(
        np.zeros((1, 9, 8, 8), np.uint8),
        sample=False,
        first=True,
        prev_action=np.zeros(1, np.float32),
    )
    assert (not torch.equal(state, torch.get_rng_state())) == eval_draws
    # One evaluation episode every episode, or three every other episode.
    a, b = RecurrentAgent(eval_draws=eval_draws), RecurrentAgent(eval_draws=eval_draws)
    run(config(every=1000, episodes=1), tmp_path / "a", a)
    run(config(every=2000, episodes=3), tmp_path / "b", b)
    assert (
        len(rows(tmp_path / "a" / "eval.csv")) == 5 and len(rows(tmp_path / "b" / "eval.csv")) == 9
    )
    assert training(a.log) == training(b.log)  # every training action and update
    assert train_curve(tmp_path / "a") == train_curve(tmp_path / "b")
    assert a.state_dict() == b.state_dict()


@pytest.mark.parametrize(
    "train_at, eval_at, frame",
    [
        (37, None, 1000),  # in the seed steps: the first episode finishes
        (333, None, 3000),  # in the third episode, among the updates: it finishes
        (250, None, 2000),  # in the second episode's last step: taken right there
        (None, 300, 1000),  # in the evaluation at frame 1000: it finishes and is saved
    ],
)
def test_a_stop_request_is_taken_at_the_episode_end_and_the_resumed_run_is_identical(
    tmp_path, train_at, eval_at, frame
):
    reference = RecurrentAgent(eval_draws=True)
    run(config(), tmp_path / "reference", reference)
    stop = StopRequest()
    first = RecurrentAgent(eval_draws=True)
    stopped = tmp_path / "stopped"
    assert run(config(), stopped, first, stop=stop, train_at=train_at, eval_at=eval_at) == "stopped"
    ckpt = torch.load(stopped / "checkpoint.pt", weights_only=True)
    assert ckpt["counters"]["frame"] == frame and ckpt["counters"]["step"] == frame // 8
    assert ckpt["episode"] is None and not ckpt["replay"]["open"]  # no episode open
    status = json.loads((stopped / "status.json").read_text())
    assert status["state"] == "running" and status["frames_done"] == frame
    assert len(rows(stopped / "train.csv")) == frame // 1000
    # The evaluation at the episode's end came before the checkpoint, once.
    assert rows(stopped / "eval.csv")[-1]["frame"] == str(frame)

    resumed = RecurrentAgent(eval_draws=True)
    assert run(config(), stopped, resumed) == "done"
    assert first.log + resumed.log == reference.log  # every call, in the same order
    assert rows(stopped / "eval.csv") == rows(tmp_path / "reference" / "eval.csv")
    assert train_curve(stopped) == train_curve(tmp_path / "reference")


def test_a_crash_mid_episode_replays_from_the_last_evaluation(tmp_path):
    reference = tmp_path / "reference"
    run(config(), reference, RecurrentAgent())
    crashed = tmp_path / "crashed"
    with pytest.raises(RuntimeError, match="simulated crash"):
        run(config(), crashed, RecurrentAgent(fail_at=300))  # in the third episode
    ckpt = torch.load(crashed / "checkpoint.pt", weights_only=True)
    assert ckpt["counters"]["frame"] == 2000 and ckpt["episode"] is None
    assert run(config(), crashed, RecurrentAgent()) == "done"
    assert rows(crashed / "eval.csv") == rows(reference / "eval.csv")
    assert train_curve(crashed) == train_curve(reference)


def test_a_non_recurrent_agent_still_stops_and_checkpoints_mid_episode(tmp_path):
    stop = StopRequest()

    def make_env(cfg, seed):
        return StoppingEnv(cfg, seed, stop, 333 if seed == cfg.seed else None)

    result = train(
        config(),
        tmp_path,
        device="cpu",
        make_env_fn=make_env,
        make_agent_fn=lambda *a: FakeAgent(),
        stop=stop,
    )
    assert result == "stopped"
    ckpt = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert ckpt["counters"]["frame"] == 333 * 8 and ckpt["episode"]["env"] == {"t": 333 * 8 - 2000}
    # A recurrent agent cannot take that episode up: its state is not in the checkpoint.
    with pytest.raises(RuntimeError, match="keeps an episode in progress"):
        train(
            config(),
            tmp_path,
            device="cpu",
            make_env_fn=FakeEnv,
            make_agent_fn=lambda *a: RecurrentAgent(),
        )


# -- the seed phase, rounded up to an episode end, and the pretraining there


@pytest.fixture
def pretrainer(monkeypatch):
    """An algorithm whose config has `pretrain_updates` (DrQ's settings otherwise)."""
    entry = AlgorithmEntry(PretrainConfig, RecurrentAgent, drq.PRESETS, {})
    monkeypatch.setitem(ALGORITHMS, PRETRAINER, entry)


@pytest.mark.parametrize(
    "seed_steps, end",
    [
        (100, STEPS),  # rounded up to the first episode's end (no evaluation there)
        (130, 2 * STEPS),  # to the second's, where an evaluation falls
        (2 * STEPS, 2 * STEPS),  # a multiple of the episode: no rounding at all
    ],
)
def test_pretraining_starts_at_the_first_episode_end_at_or_after_the_seed_steps(
    tmp_path, pretrainer, seed_steps, end
):
    cfg = config(every=2000, episodes=1, seed_steps=seed_steps, pretrain=5)
    agent = RecurrentAgent()
    assert run(cfg, tmp_path, agent) == "done"
    log = agent.log
    done = [s for s in steps(log) if s[0] == "train"]
    assert [s[2] for s in done[:end]] == seed_actions(cfg, end)  # random to the episode's end
    assert all(s[1] == s[2] for s in done[end:])
    at = log.index(("pretrain", 0, end))
    # All five in order, with the seed phase's transitions in the replay, after everything
    # of the seed phase (and the evaluation at its end) and before the next episode's reset.
    assert log[at : at + 6] == [*(("pretrain", i, end) for i in range(5)), ("reset", "train")]
    assert [e for e in log[:at] if e[0] in ("update", "pretrain")] == []
    assert sum(1 for e in log[:at] if e[0] == "step" and e[1] == "train") == end
    assert log[at + 6][:3] == ("act", True, True) and log[at + 8] == ("update", end + 1)
    assert [e[1] for e in log if e[0] == "update"] == list(range(end + 1, 4000 // 8 + 1))
    ckpt = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert ckpt["counters"]["pretrain_done"] == 5


@pytest.mark.parametrize("k", [2, 4])  # in the middle; at the last update
def test_a_stop_during_pretraining_leaves_no_episode_open_and_resumes_exactly(
    tmp_path, pretrainer, k
):
    cfg = config(every=2000, episodes=1, seed_steps=130, pretrain=5)
    reference = RecurrentAgent(eval_draws=True)
    run(cfg, tmp_path / "reference", reference)
    stop = StopRequest()

    def request(i):
        if i == k:
            stop.set()

    first = RecurrentAgent(eval_draws=True, hook=request)
    stopped = tmp_path / "stopped"
    assert run(cfg, stopped, first, stop=stop) == "stopped"
    ckpt = torch.load(stopped / "checkpoint.pt", weights_only=True)
    assert ckpt["counters"]["step"] == 2 * STEPS and ckpt["counters"]["pretrain_done"] == k + 1
    assert ckpt["episode"] is None and not ckpt["replay"]["open"]
    assert first.log[-1] == ("pretrain", k, 2 * STEPS)  # taken after that update

    resumed = RecurrentAgent(eval_draws=True)
    assert run(cfg, stopped, resumed) == "done"
    assert first.log + resumed.log == reference.log
    assert rows(stopped / "eval.csv") == rows(tmp_path / "reference" / "eval.csv")
    assert train_curve(stopped) == train_curve(tmp_path / "reference")
