"""The DMC pixel environments, with real MuJoCo rendering."""

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from tasks import DMC_RANGE, PAPER_TASKS, SUITES, TASKS, make_env


def make(task="dmc/cartpole-swingup", seed=0, size=32, stack=3, repeat=None):
    return make_env(task, seed=seed, render_size=size, frame_stack=stack, action_repeat=repeat)


def test_paper_suite_has_the_eight_tasks():
    assert set(SUITES["dmc"]) == {
        "dmc/cheetah-run",
        "dmc/walker-walk",
        "dmc/ball_in_cup-catch",
        "dmc/finger-spin",
        "dmc/acrobot-swingup",
        "dmc/humanoid-run",
        "dmc/hopper-hop",
        "dmc/fish-swim",
    }
    assert {"dmc/cartpole-swingup", "dmc/reacher-easy"} <= set(TASKS)
    # PlaNet's action repeats where it defines them.
    assert TASKS["dmc/cartpole-swingup"].action_repeat == 8
    assert TASKS["dmc/walker-walk"].action_repeat == 2
    assert all(t.return_range == DMC_RANGE for t in TASKS.values() if t.suite == "dmc")


def test_paper_rows_are_the_dmc_suite_then_sapien_in_the_papers_order():
    assert PAPER_TASKS[:8] == SUITES["dmc"]
    assert PAPER_TASKS[0] == "dmc/cheetah-run" and PAPER_TASKS[7] == "dmc/fish-swim"
    assert [t.split("-")[-1] for t in PAPER_TASKS[8:]] == ["uh", "ud", "hd", "uhd"]
    assert len(set(PAPER_TASKS)) == 12


def test_physics_is_the_state_the_environment_steps_and_renders():
    env = make(size=32, stack=1)
    obs, _ = env.reset(seed=1)
    physics = env.physics
    qpos = physics.data.qpos.copy()
    assert qpos.shape == (2,)  # cartpole: cart position, pole angle
    np.testing.assert_array_equal(physics.render(32, 32, camera_id=0).transpose(2, 0, 1), obs[0])
    obs, *_ = env.step(np.ones(1, dtype=np.float32))
    assert env.physics is physics and not np.array_equal(physics.data.qpos, qpos)
    np.testing.assert_array_equal(physics.render(32, 32, camera_id=0).transpose(2, 0, 1), obs[0])
    with pytest.raises(AttributeError):
        env.physics = None


def test_observation_layout_and_frame_stack():
    env = make(size=32, stack=3)
    obs, _ = env.reset()
    assert obs.shape == (1, 9, 32, 32) and obs.dtype == np.uint8
    assert env.observation_space.shape == obs.shape
    # At reset the stack holds copies of the first frame.
    np.testing.assert_array_equal(obs[0, 0:3], obs[0, 6:9])
    first = obs[0, 6:9].copy()
    obs, *_ = env.step(np.ones(1, dtype=np.float32))
    np.testing.assert_array_equal(obs[0, 3:6], first)  # the stack shifts by one frame
    np.testing.assert_array_equal(obs[0, 6:9], env.last_frame[0])
    assert not np.array_equal(obs[0, 6:9], first)


def test_action_repeat_sums_rewards_and_stops_at_the_episode_end():
    repeated = make(repeat=8)
    single = make(repeat=1)
    repeated.reset(seed=3)
    single.reset(seed=3)
    action = np.array([0.5], dtype=np.float32)
    _, r8, *_ = repeated.step(action)
    r1 = sum(single.step(action)[1] for _ in range(8))
    assert r8 == pytest.approx(r1, rel=1e-9)

    # 1000 simulator steps make an episode: 125 agent steps at repeat 8, then truncation.
    env = make(repeat=8)
    env.reset()
    for t in range(125):
        _, _, terminated, truncated, info = env.step(action)
        assert info["frames"] == 8 * (t + 1)
    assert truncated and not terminated and info["discount"] == 1.0


def test_same_seed_same_observations():
    a, b, c = make(seed=5), make(seed=5), make(seed=6)
    oa, ob, oc = a.reset()[0], b.reset()[0], c.reset()[0]
    np.testing.assert_array_equal(oa, ob)
    assert not np.array_equal(oa, oc)
    action = np.array([-0.3], dtype=np.float32)
    np.testing.assert_array_equal(a.step(action)[0], b.step(action)[0])


def test_actions_are_scaled_from_unit_box():
    env = make()
    assert env.action_space.low.min() == -1.0 and env.action_space.high.max() == 1.0
    with pytest.raises(ValueError, match="action shape"):
        env.reset()
        env.step(np.zeros(3, dtype=np.float32))


def test_gymnasiums_env_checker_passes():
    """gymnasium's own API check: spaces, reset's seeding (`super().reset(seed=seed)`), the
    types step returns, determinism of a seeded reset and step, fresh arrays on every call.
    skip_render_check: the environment declares no render modes (it renders its observations
    itself), and with no gymnasium registration (`env.spec`) the checker could only warn that
    it cannot make the environment again to try them."""
    env = make(size=16, stack=3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=True)
    # The checker compares seeded resets' observations only for registered environments.
    first = env.reset(seed=123)[0]
    env.step(env.action_space.sample())
    np.testing.assert_array_equal(env.reset(seed=123)[0], first)


def test_the_models_own_cameras_as_views():
    """`cameras` renders the model's cameras as the leading views axis, in order: cheetah's
    side (0) and back (1) views of the same state."""
    env = make_env(
        "dmc/cheetah-run", seed=0, render_size=32, frame_stack=3, action_repeat=4, cameras=(0, 1)
    )
    obs, _ = env.reset(seed=2)
    assert obs.shape == env.observation_space.shape == (2, 9, 32, 32)
    assert not np.array_equal(obs[0], obs[1])
    physics = env.physics
    for view, cam in enumerate((0, 1)):
        np.testing.assert_array_equal(
            obs[view, 6:9], physics.render(32, 32, camera_id=cam).transpose(2, 0, 1)
        )
    obs, *_ = env.step(np.zeros(6, dtype=np.float32))
    assert obs.shape == (2, 9, 32, 32) and env.last_frame.shape == (2, 3, 32, 32)
    back = make_env(
        "dmc/cheetah-run", seed=0, render_size=32, frame_stack=3, action_repeat=4, cameras=(1,)
    )
    np.testing.assert_array_equal(back.reset(seed=2)[0][0], env.reset(seed=2)[0][1])


def test_a_camera_the_model_lacks_fails_with_one_line():
    with pytest.raises(ValueError) as err:
        make_env("dmc/cheetah-run", seed=0, render_size=16, frame_stack=1, cameras=(0, 2))
    (line,) = str(err.value).splitlines()
    assert line == (
        "cameras=0,2: no camera 2; dmc/cheetah-run's model has 2 cameras, valid ids: 0, 1"
    )
