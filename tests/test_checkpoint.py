"""Checkpoints hold only tensors and plain python values, so that resuming loads them with
`torch.load(..., weights_only=True)` and opening a shared run folder never runs code from it:
real runs resume from them exactly, every state round-trips bit for bit, and a checkpoint that
would run code is refused."""

import random
from pathlib import Path

import numpy as np
import pytest
import torch
from test_loop import FakeAgent, FakeEnv, rows

from algorithms import ALGORITHMS
from algorithms.common.replay import Replay
from harness.config import resolve
from harness.errors import UserError
from harness.loop import _arrays, _plain, _rng_state, _set_rng_state, default_agent_factory, train
from tasks import TASKS, make_env
from tasks.dmc import EPISODE_MODEL_FIELDS
from tasks.rng import numpy_random_state

TASK = "dmc/cartpole-swingup"
ALGOS = ["rad", "drq", "smuco"]
PLAIN = (int, float, str, bool, type(None))


@pytest.fixture(autouse=True)
def one_thread():
    """Small tensors run faster on one thread; train(threads=1) sets it for the process."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def not_plain(obj, where: str = "") -> list[str]:
    """Where `obj` holds anything but tensors and plain python values (numpy included)."""
    if isinstance(obj, torch.Tensor) or type(obj) in PLAIN:
        return []
    if type(obj) in (list, tuple):
        return [w for i, x in enumerate(obj) for w in not_plain(x, f"{where}[{i}]")]
    if isinstance(obj, dict):
        keys = [w for k in obj for w in not_plain(k, f"{where} key")]
        return keys + [w for k, v in obj.items() for w in not_plain(v, f"{where}.{k}")]
    return [f"{where}: {type(obj).__name__}"]


def assert_same(a, b, where: str = "") -> None:
    """Equal values of equal types; tensors equal in dtype, shape and every element."""
    assert type(a) is type(b), f"{where}: {type(a).__name__} != {type(b).__name__}"
    if isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape, f"{where}: {a.dtype} {a.shape}"
        assert torch.equal(a, b), where
    elif isinstance(a, dict):
        assert list(a) == list(b), where
        for k in a:
            assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def reload(state, path: Path):
    torch.save(state, path)
    return torch.load(path, weights_only=True)


# -- whole runs on the real task


def real_config(algo: str):
    # Episodes of 10 agent steps (action repeat 100) keep each run to a few seconds.
    sets = {"action_repeat": "100", "seed_steps": "4", "eval_episodes": "1"}
    return resolve(algo, TASK, 0, "debug", 2000, sets | {"eval_every_frames": "1000"})


def crashing_agent(at_step: int):
    def make(*args):
        agent = default_agent_factory(*args)
        update = agent.update

        def crash(replay, step):
            if step == at_step:
                raise RuntimeError("simulated crash")
            return update(replay, step)

        agent.update = crash
        return agent

    return make


def test_a_real_smuco_run_resumes_exactly_from_a_weights_only_checkpoint(tmp_path):
    # RAD and DrQ resume from real checkpoints in test_runs.py (kill -9, --extend).
    cfg, cpu = real_config("smuco"), dict(device="cpu", threads=1)
    train(cfg, tmp_path / "reference", **cpu)
    crashed = tmp_path / "crashed"
    with pytest.raises(RuntimeError, match="simulated crash"):  # after the checkpoint at 1000
        train(cfg, crashed, make_agent_fn=crashing_agent(15), **cpu)
    ckpt = torch.load(crashed / "checkpoint.pt", weights_only=True)
    assert ckpt["counters"]["frame"] == 1000 and len(ckpt["replay"]["episodes"]) == 1
    assert ckpt["replay"]["episodes"][0]["frames"].dtype == torch.uint8
    train(cfg, crashed, **cpu)
    assert rows(crashed / "eval.csv") == rows(tmp_path / "reference" / "eval.csv")


# -- each state on its own


def agent_and_replay(algo: str, seed: int):
    torch.manual_seed(seed)
    cfg = resolve(algo, TASK, 0, "debug").agent
    obs_shape = (1, 3 * cfg.frame_stack, cfg.render_size, cfg.render_size)
    agent = ALGORITHMS[algo].agent(cfg, obs_shape, 1, torch.device("cpu"))
    replay = Replay(1000, cfg.frame_stack, 20, 1, seed=seed)
    return agent, replay


def fill(replay: Replay, size: int) -> None:
    """Two whole episodes (one ended early) and an open one, of random frames."""
    rng = np.random.default_rng(0)
    frame = lambda: rng.integers(0, 256, (1, 3, size, size), dtype=np.uint8)  # noqa: E731
    for steps, ends in ((20, True), (12, True), (7, False)):
        replay.start_episode(frame())
        for t in range(steps):
            replay.add(rng.uniform(-1, 1, 1), rng.uniform(), 1.0, frame(), ends and t == steps - 1)


@pytest.mark.parametrize("algo", ALGOS)
def test_agent_and_replay_round_trip_through_a_weights_only_load(tmp_path, algo):
    agent, replay = agent_and_replay(algo, seed=0)
    fill(replay, agent.cfg.render_size)
    for step in (1, 2):  # optimizer moments and step counts exist
        agent.update(replay, step)
    state = {"agent": agent.state_dict(), "replay": replay.state_dict()}
    assert not_plain(state) == []
    loaded = reload(state, tmp_path / "state.pt")
    clone, clone_replay = agent_and_replay(algo, seed=1)
    clone.load_state_dict(loaded["agent"])
    clone_replay.load_state_dict(loaded["replay"])
    assert_same(clone.state_dict(), agent.state_dict(), "agent")
    assert_same(clone_replay.state_dict(), replay.state_dict(), "replay")  # dtypes, shapes
    # The same batches, the same updates, and the open episode goes on in both.
    batch, clone_batch = replay.sample_sequences(16, 2), clone_replay.sample_sequences(16, 2)
    for key, value in batch.items():
        np.testing.assert_array_equal(clone_batch[key], value)
    torch.manual_seed(7)
    metrics = agent.update(replay, 3)
    torch.manual_seed(7)
    assert clone.update(clone_replay, 3) == metrics
    for r in (replay, clone_replay):
        r.add(np.zeros(1, np.float32), 0.0, 1.0, replay.episodes[-1].frames[0], False)
    assert_same(clone_replay.state_dict(), replay.state_dict(), "replay")


def test_global_rngs_round_trip_bit_exactly(tmp_path):
    random.seed(1)
    np.random.seed(1)
    torch.manual_seed(1)
    np.random.standard_normal()  # leaves a cached gaussian in numpy's state
    state = _rng_state()
    assert not_plain(state) == [] and state["numpy"][3] == 1
    np.testing.assert_array_equal(numpy_random_state(state["numpy"])[1], np.random.get_state()[1])

    def draws():
        return (
            random.random(),
            np.random.standard_normal(3).tolist(),
            np.random.randint(1 << 30),
            torch.rand(3).tolist(),
        )

    expected = draws()
    random.seed(2)
    np.random.seed(2)
    torch.manual_seed(2)
    _set_rng_state(reload(state, tmp_path / "rng.pt"))
    assert draws() == expected


def test_the_task_rng_round_trips_bit_exactly(tmp_path):
    env = make_env(TASK, seed=0, render_size=16, frame_stack=1, action_repeat=8)
    try:
        env.reset()
        state = env.get_rng_state()
        assert not_plain(state) == []
        env.reset()
        expected = env.physics.data.qpos.copy()
        env.reset()
        assert not np.array_equal(env.physics.data.qpos, expected)  # resets do draw
        env.set_rng_state(reload(state, tmp_path / "env.pt"))
        env.reset()
        np.testing.assert_array_equal(env.physics.data.qpos, expected)
    finally:
        env.close()


@pytest.mark.parametrize("task", ["dmc/cartpole-swingup", "dmc/reacher-easy", "dmc/finger-spin"])
def test_an_episode_in_progress_goes_on_exactly_in_a_fresh_environment(tmp_path, task):
    # reacher places its target and finger sets its damping when an episode starts; episodes
    # of 40 agent steps (action repeat 25) keep it to seconds.
    def make(seed):
        return make_env(task, seed=seed, render_size=16, frame_stack=3, action_repeat=25)

    env, fresh = make(0), make(1)
    try:
        actions = np.random.default_rng(0).uniform(-1, 1, (40, *env.action_space.shape))
        env.reset()
        for action in actions[:13]:
            env.step(action)
        state = _plain(env.get_state())
        assert not_plain(state) == []
        fresh.set_state(_arrays(reload(state, tmp_path / "episode.pt")))
        fresh.set_rng_state(env.get_rng_state())
        for t, action in enumerate(actions[13:], 13):
            expected, got = env.step(action), fresh.step(action)
            np.testing.assert_array_equal(got[0], expected[0], err_msg=f"step {t}")
            assert got[1:] == expected[1:], f"step {t}"
            if expected[3]:
                break
        assert expected[3] and expected[4]["frames"] == 1000  # to the episode's end
        other = make_env("dmc/walker-walk", seed=0, render_size=16, frame_stack=3)
        with pytest.raises(ValueError, match=r"physics state of shape \(\d+,\); dmc/walker-walk"):
            other.set_state(_arrays(state))
        other.close()
    finally:
        env.close()
        fresh.close()


def test_every_dmc_task_changes_only_the_saved_model_arrays_when_an_episode_starts():
    """A fresh environment takes a mid-episode state without a reset: what a reset sets in the
    MuJoCo model must be in the state (`EPISODE_MODEL_FIELDS`). (SAPIEN's state is the
    episode's seed and actions, replayed: tests/test_sapien.py.)"""

    def model_arrays(env):
        model = env.physics.model.ptr
        names = [n for n in dir(model) if not n.startswith("_")]
        return {n: getattr(model, n).copy() for n in names if type(getattr(model, n)) is np.ndarray}

    changed = set()
    for task in (t for t, spec in TASKS.items() if spec.suite == "dmc"):
        env = make_env(task, seed=0, render_size=16, frame_stack=1)
        try:
            built = model_arrays(env)
            for seed in (1, 2):
                env.reset(seed=seed)
                now = model_arrays(env)
                changed |= {n for n in built if not np.array_equal(built[n], now[n])}
        finally:
            env.close()
    assert changed <= set(EPISODE_MODEL_FIELDS), changed
    assert changed == {"geom_pos", "dof_damping", "site_rgba"}  # the list has no dead entries


# -- a checkpoint that would run code


def _leave_a_mark(path: str) -> None:
    Path(path).write_text("this ran while the checkpoint was unpickled")


class _Payload:
    def __init__(self, mark: Path) -> None:
        self.mark = mark

    def __reduce__(self):
        return _leave_a_mark, (str(self.mark),)


def test_a_checkpoint_that_would_run_code_is_refused_on_resume(tmp_path):
    cfg = resolve("drq", TASK, 0, "debug", 2000, {"eval_every_frames": "1000", "seed_steps": "100"})
    run = tmp_path / "run"
    fake = dict(device="cpu", make_env_fn=FakeEnv)
    with pytest.raises(RuntimeError, match="simulated crash"):
        train(cfg, run, make_agent_fn=lambda *a: FakeAgent(fail_at=150), **fake)
    ckpt, mark = run / "checkpoint.pt", tmp_path / "mark"
    torch.save({"agent": _Payload(mark)}, ckpt)
    torch.load(ckpt, weights_only=False)  # the payload is live: an unrestricted load runs it
    assert mark.exists()
    mark.unlink()
    with pytest.raises(UserError, match="checkpoint.pt") as err:  # one line, naming the file
        train(cfg, run, make_agent_fn=lambda *a: FakeAgent(), **fake)
    assert str(ckpt) in str(err.value) and "\n" not in str(err.value)
    assert not mark.exists()
