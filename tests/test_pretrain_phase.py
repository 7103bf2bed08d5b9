"""The loop's pretraining phase (`pretrain_updates`, `Agent.pretrain`) with the fake environment
and agent of test_loop, and the per-preset task settings of `config.resolve`
(`AlgorithmEntry.preset_task_overrides`)."""

import dataclasses
import json

import numpy as np
import pytest
import torch
from test_loop import FakeAgent, FakeEnv, rows, train_curve

from algorithms import ALGORITHMS, AlgorithmEntry, drq
from harness.config import check_preset_task_overrides, resolve
from harness.errors import UserError
from harness.loop import NonFiniteLoss, StopRequest, train
from tasks import TASKS

TASK = "dmc/cartpole-swingup"  # action repeat 8: 125 agent steps per 1000-frame episode
ALGO = "pretrainer"


@dataclasses.dataclass(frozen=True)
class PretrainConfig(drq.DrQConfig):
    pretrain_updates: int = 0
    """Representation-only updates once the seed steps are done."""


class PretrainAgent(FakeAgent):
    """A FakeAgent with a pretraining phase whose updates move its actions (so eval.csv depends
    on them and on the replay's samples), logging the order of what the loop calls."""

    def __init__(self, hook=None, nan_at=None):
        super().__init__()
        self.log: list[tuple] = []
        self.hook, self.pretrain_nan_at = hook, nan_at
        self.bias = 0.0

    def act(self, obs, *, sample):
        if sample:
            self.log.append(("act",))
        return np.array([(0.25 if sample else 0.0) + self.bias], np.float32)

    def update(self, replay, step):
        self.log.append(("update", step))
        return super().update(replay, step)

    def pretrain(self, replay, i):
        self.log.append(("pretrain", i, replay.num_transitions))
        if self.hook is not None:
            self.hook(i)
        batch = replay.sample_transitions(4)
        self.bias += 1e-3 * float(batch["reward"].mean())
        return {"ceb_loss": float("nan") if i == self.pretrain_nan_at else 1.0 / (i + 1)}

    def state_dict(self):
        return super().state_dict() | {"bias": self.bias}

    def load_state_dict(self, state):
        super().load_state_dict(state)
        self.bias = state["bias"]

    def pretrained(self):
        return [entry[1] for entry in self.log if entry[0] == "pretrain"]


@pytest.fixture(autouse=True)
def pretrainer(monkeypatch):
    """An algorithm whose config has `pretrain_updates` (DrQ's settings otherwise)."""
    entry = AlgorithmEntry(PretrainConfig, PretrainAgent, drq.PRESETS, {})
    monkeypatch.setitem(ALGORITHMS, ALGO, entry)


def config(n=5, seed_steps=100, algo=ALGO, frames=4000):
    sets = {"eval_every_frames": "1000", "eval_episodes": "2", "seed_steps": str(seed_steps)}
    if n is not None:
        sets["pretrain_updates"] = str(n)
    return resolve(algo, TASK, 0, "debug", frames, sets)


def run(cfg, path, agent, **kwargs):
    return train(
        cfg, path, device="cpu", make_env_fn=FakeEnv, make_agent_fn=lambda *a: agent, **kwargs
    )


def status(path):
    return json.loads((path / "status.json").read_text())


@pytest.mark.parametrize("seed_steps", [100, 250])  # 250: at an episode's end (and evaluation)
def test_pretraining_runs_once_between_the_seed_steps_and_the_first_update(tmp_path, seed_steps):
    agent = PretrainAgent()
    assert run(config(n=5, seed_steps=seed_steps), tmp_path, agent) == "done"
    first = next(k for k, entry in enumerate(agent.log) if entry[0] == "pretrain")
    # Nothing learned or acted before it, every seed step's transition in the replay at each
    # call, all five in order, then the first sampled action and the first update.
    assert first == 0
    assert agent.log[:5] == [("pretrain", i, seed_steps) for i in range(5)]
    assert agent.log[5:7] == [("act",), ("update", seed_steps + 1)]
    assert agent.pretrained() == [0, 1, 2, 3, 4]
    assert agent.updates == 4000 // 8 - seed_steps
    ckpt = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert ckpt["counters"]["pretrain_done"] == 5
    # train.csv keeps its columns: the pretraining metrics are checked, not written.
    assert "ceb_loss" not in rows(tmp_path / "train.csv")[0]


@pytest.mark.parametrize("n, algo", [(0, ALGO), (None, ALGO), (None, "drq")])
def test_no_pretraining_without_pretrain_updates(tmp_path, n, algo):
    agent = PretrainAgent()
    assert run(config(n=n, algo=algo), tmp_path, agent) == "done"
    assert agent.pretrained() == []
    assert agent.updates == 4000 // 8 - 100
    assert "pretrain_total" not in status(tmp_path)


@pytest.mark.parametrize("seed_steps", [100, 250])
@pytest.mark.parametrize("k", [2, 6])  # in the middle; at the last update
def test_a_stop_during_pretraining_resumes_it_without_repeating_or_skipping(
    tmp_path, seed_steps, k
):
    cfg = config(n=7, seed_steps=seed_steps)
    reference = PretrainAgent()
    run(cfg, tmp_path / "reference", reference)
    stop = StopRequest()

    def request(i):
        if i == k:
            stop.set()

    first = PretrainAgent(hook=request)
    stopped = tmp_path / "stopped"
    assert run(cfg, stopped, first, stop=stop) == "stopped"
    ckpt = torch.load(stopped / "checkpoint.pt", weights_only=True)
    assert ckpt["counters"]["step"] == seed_steps and ckpt["counters"]["pretrain_done"] == k + 1
    assert ckpt["episode"] is not None  # left open, as a stop mid-episode leaves it
    assert status(stopped)["state"] == "running"
    assert (status(stopped)["pretrain_done"], status(stopped)["pretrain_total"]) == (k + 1, 7)
    assert not any(entry[0] in ("act", "update") for entry in first.log)

    resumed = PretrainAgent()
    assert run(cfg, stopped, resumed) == "done"
    assert first.pretrained() + resumed.pretrained() == list(range(7))  # each once, in order
    assert first.log + resumed.log == reference.log
    assert rows(stopped / "eval.csv") == rows(tmp_path / "reference" / "eval.csv")
    assert train_curve(stopped) == train_curve(tmp_path / "reference")


@pytest.mark.parametrize("seed_steps", [100, 250])  # last checkpoint at frame 0; at frame 2000
def test_a_run_killed_in_pretraining_replays_it_from_its_checkpoint(tmp_path, seed_steps):
    cfg = config(n=7, seed_steps=seed_steps)
    reference = PretrainAgent()
    run(cfg, tmp_path / "reference", reference)

    def crash(i):
        if i == 4:
            raise RuntimeError("simulated kill")

    killed = tmp_path / "killed"
    with pytest.raises(RuntimeError, match="simulated kill"):
        run(cfg, killed, PretrainAgent(hook=crash))
    ckpt = torch.load(killed / "checkpoint.pt", weights_only=True)
    frame = 0 if seed_steps == 100 else 2000
    assert ckpt["counters"]["frame"] == frame and ckpt["counters"]["pretrain_done"] == 0
    resumed = PretrainAgent()
    assert run(cfg, killed, resumed) == "done"
    assert resumed.pretrained() == list(range(7))  # all replayed from the checkpoint
    # Neither checkpoint is past an update or a sampled action: the resumed run calls
    # exactly what the uninterrupted one did, in the same order, on the same replay sizes.
    assert resumed.log == reference.log
    assert rows(killed / "eval.csv") == rows(tmp_path / "reference" / "eval.csv")
    assert train_curve(killed) == train_curve(tmp_path / "reference")


def test_a_checkpoint_without_pretrain_done_still_loads(tmp_path):
    """A checkpoint written before the field existed resumes (no pretraining was configured)."""
    cfg = config(n=None, algo="drq")
    run(cfg, tmp_path / "reference", FakeAgent())
    old = tmp_path / "old"
    with pytest.raises(RuntimeError, match="simulated crash"):
        run(cfg, old, FakeAgent(fail_at=300))
    ckpt = torch.load(old / "checkpoint.pt", weights_only=True)
    del ckpt["counters"]["pretrain_done"]
    torch.save(ckpt, old / "checkpoint.pt")
    assert run(cfg, old, FakeAgent()) == "done"
    assert rows(old / "eval.csv") == rows(tmp_path / "reference" / "eval.csv")


def test_status_shows_the_pretraining_updates_done(tmp_path):
    seen = {}

    def look(i):
        if i in (0, 150, 249):
            seen[i] = status(tmp_path)

    run(config(n=250), tmp_path, PretrainAgent(hook=look))
    assert {i: (s["pretrain_done"], s["pretrain_total"]) for i, s in seen.items()} == {
        0: (0, 250),
        150: (100, 250),
        249: (200, 250),
    }
    assert all(s["state"] == "running" and s["frames_trained"] == 800 for s in seen.values())
    final = status(tmp_path)
    assert (final["state"], final["pretrain_done"], final["pretrain_total"]) == ("done", 250, 250)


def test_a_non_finite_pretraining_metric_fails_the_run(tmp_path):
    with pytest.raises(NonFiniteLoss, match="ceb_loss=nan in pretraining update 3 of 5"):
        run(config(n=5), tmp_path, PretrainAgent(nan_at=3))


# -- per-preset task settings in config.resolve

CHEETAH = "dmc/cheetah-run"  # action repeat 4 in the task table


def register(monkeypatch, preset_task_overrides, task_overrides=None):
    entry = AlgorithmEntry(
        drq.DrQConfig,
        drq.DrQAgent,
        drq.PRESETS,
        task_overrides if task_overrides is not None else {CHEETAH: {"seed_steps": 10_000}},
        preset_task_overrides,
    )
    monkeypatch.setitem(ALGORITHMS, "layered", entry)


def test_preset_task_overrides_apply_under_their_preset_between_task_overrides_and_set(
    monkeypatch,
):
    register(
        monkeypatch,
        {"cpu": {CHEETAH: {"seed_steps": 500, "action_repeat": 0, "frames": 20_000}}},
        task_overrides={CHEETAH: {"seed_steps": 10_000, "lr": 5e-4, "action_repeat": 2}},
    )
    cpu = resolve("layered", CHEETAH, 0, "cpu")
    assert cpu.agent.seed_steps == 500  # above TASK_OVERRIDES
    assert cpu.agent.lr == 5e-4  # what it does not set stays
    assert cpu.agent.render_size == drq.PRESETS["cpu"]["render_size"]
    assert cpu.action_repeat == TASKS[CHEETAH].action_repeat == 4  # 0: the task table's
    assert cpu.train.frames == 20_000
    assert cpu.train.eval_episodes == 5  # the cpu loop preset below it
    # Below --frames and --set.
    assert resolve("layered", CHEETAH, 0, "cpu", 30_000).train.frames == 30_000
    sets = {"seed_steps": "7", "action_repeat": "8"}
    cfg = resolve("layered", CHEETAH, 0, "cpu", overrides=sets)
    assert (cfg.agent.seed_steps, cfg.action_repeat) == (7, 8)
    # Other presets and other tasks do not see it.
    paper = resolve("layered", CHEETAH, 0, "paper")
    assert (paper.agent.seed_steps, paper.action_repeat, paper.train.frames) == (10_000, 2, 500_000)
    debug = resolve("layered", CHEETAH, 0, "debug")
    assert (debug.agent.seed_steps, debug.action_repeat) == (10_000, 2)
    other = resolve("layered", TASK, 0, "cpu")
    assert other.agent.seed_steps == drq.PRESETS["cpu"]["seed_steps"]
    assert other.train.frames == 300_000


def test_without_preset_task_overrides_an_entry_resolves_as_before(monkeypatch):
    entry = AlgorithmEntry(drq.DrQConfig, drq.DrQAgent, drq.PRESETS, drq.TASK_OVERRIDES)
    assert entry.preset_task_overrides == {}
    monkeypatch.setitem(ALGORITHMS, "plain", entry)
    for preset in ("paper", "cpu", "debug"):
        assert (
            resolve("plain", CHEETAH, 0, preset).agent == resolve("drq", CHEETAH, 0, preset).agent
        )


@pytest.mark.parametrize(
    "table, named, valid",
    [
        ({"gpu": {CHEETAH: {"seed_steps": 1}}}, "'gpu'", "valid presets: paper, cpu, debug"),
        ({"cpu": {"dmc/cheetah-runn": {"seed_steps": 1}}}, "'dmc/cheetah-runn'", "valid tasks:"),
        ({"cpu": {CHEETAH: {"seed_stepz": 1}}}, "'seed_stepz'", "valid keys:"),
    ],
)
def test_bad_names_in_preset_task_overrides_are_refused(monkeypatch, table, named, valid):
    register(monkeypatch, table)
    for task in (CHEETAH, TASK):  # refused whatever the run, not only where it applies
        with pytest.raises(UserError, match="layered: preset_task_overrides") as err:
            resolve("layered", task, 0, "paper")
        assert named in str(err.value) and valid in str(err.value)
    if "tasks" in valid:
        assert TASK in str(err.value)


def test_every_registered_algorithm_has_valid_preset_task_overrides():
    for algo, entry in ALGORITHMS.items():
        check_preset_task_overrides(algo, entry)
