"""DeepMind Control tasks from pixels, rendered headless (MUJOCO_GL=egl).

The wrapper chain is one class with three visible steps: action repeat (rewards summed,
stops at the episode's end), rendering the last simulator state of the repeat only, and
frame stacking per camera. Observations are uint8 arrays of shape
(views, 3 * frame_stack, H, W), one view per camera rendered: the views axis is always there
(the task table's one camera unless `cameras` names others; the paper makes its DMC views
later, at batch time, by random crops).
"""

from __future__ import annotations

import logging
import os
from collections import deque
from functools import cache

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control picks its renderer

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from dm_control import mujoco, suite  # noqa: E402
from mujoco import mj_forward, mj_getState, mj_setState, mj_stateSize, mjtState  # noqa: E402

from tasks.rng import numpy_random_state, plain_random_state  # noqa: E402
from tasks.spec import TaskSpec  # noqa: E402

EPISODE_MODEL_FIELDS = ("geom_pos", "dof_damping", "site_rgba")
"""The model arrays the tasks set when an episode starts: reacher's and fish's target
positions, finger's hinge damping and site colours (tests/test_checkpoint.py checks that no
task of the table changes any other)."""
INTEGRATION = mjtState.mjSTATE_INTEGRATION
"""MuJoCo's full integration state: time, qpos, qvel, act, warm start, controls, applied
forces, mocap and equality states; what `mj_step` reads."""


@cache
def camera_count(spec: TaskSpec) -> int:
    """How many cameras the task's MuJoCo model has (cheetah: 2, side and back). Quietly:
    what compiling the model logs (cheetah.xml's deprecated `settotalmass`, which dm_control
    passes to the `absl` logger) is for the run that builds the environment to say."""
    absl = logging.getLogger("absl")
    level = absl.level
    absl.setLevel(logging.ERROR)
    try:
        env = suite.load(spec.domain, spec.task)
    finally:
        absl.setLevel(level)
    try:
        return int(env.physics.model.ncam)
    finally:
        env.close()


def check_cameras(spec: TaskSpec, cameras: tuple[int, ...], count: int) -> None:
    """Raises ValueError, in one line naming the valid ids, unless `cameras` is one or more
    of the `count` camera ids of the task's model."""
    bad = [c for c in cameras if not 0 <= c < count]
    if bad or not cameras:
        ids = ",".join(map(str, cameras))
        what = f"no camera {', '.join(map(str, bad))}" if bad else "no camera given"
        raise ValueError(
            f"cameras={ids}: {what}; {spec.id}'s model has {count} cameras, "
            f"valid ids: {', '.join(map(str, range(count)))}"
        )


class DMCEnv(gym.Env):
    """A gymnasium-style pixel environment around one dm_control task."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        spec: TaskSpec,
        *,
        seed: int,
        render_size: int,
        frame_stack: int,
        action_repeat: int,
        cameras: tuple[int, ...] | None = None,
    ) -> None:
        """`cameras`: the model's camera ids rendered as the views, in order (None: the task
        table's)."""
        spec.check_action_repeat(action_repeat)
        self.spec_ = spec
        self.render_size = render_size
        self.frame_stack = frame_stack
        self.action_repeat = action_repeat
        self.cameras = spec.cameras if cameras is None else tuple(cameras)
        # dm_control's own time limit is 1000 control steps for every task used here.
        self._env = suite.load(spec.domain, spec.task, task_kwargs={"random": seed})
        check_cameras(spec, self.cameras, self._env.physics.model.ncam)
        self._steps = 0
        self._frames: deque[np.ndarray] = deque(maxlen=frame_stack)

        a_spec = self._env.action_spec()
        self._a_low = a_spec.minimum.astype(np.float64)
        self._a_high = a_spec.maximum.astype(np.float64)
        shape = (len(self.cameras), 3 * frame_stack, render_size, render_size)
        self.observation_space = gym.spaces.Box(0, 255, shape=shape, dtype=np.uint8)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=a_spec.shape, dtype=np.float32)

    # -- the random state of the task, saved in checkpoints so resets stay reproducible
    def get_rng_state(self) -> tuple:
        """Plain python values (`tasks.rng`), for a checkpoint loaded with weights_only."""
        return plain_random_state(self._env.task.random.get_state())

    def set_rng_state(self, state: tuple) -> None:
        self._env.task.random.set_state(numpy_random_state(state))

    # -- the episode in progress, saved in a checkpoint taken mid-episode
    def get_state(self) -> dict:
        """Everything the rest of the episode depends on but the task's RNG (`get_rng_state`),
        as numpy arrays and plain values: MuJoCo's integration state, the model arrays the task
        set at reset, dm_control's step counter, the frame stack and the frame count."""
        model, data = self._env.physics.model.ptr, self._env.physics.data.ptr
        physics = np.empty(mj_stateSize(model, INTEGRATION), dtype=np.float64)
        mj_getState(model, data, physics, INTEGRATION)
        return {
            "physics": physics,
            "model": {name: getattr(model, name).copy() for name in EPISODE_MODEL_FIELDS},
            "control_steps": int(self._env._step_count),
            "reset_next_step": bool(self._env._reset_next_step),
            "frames": self._steps,
            "stack": np.stack(self._frames),
        }

    def set_state(self, state: dict) -> None:
        """The inverse of `get_state`, on an environment of the same task: the episode goes on
        from there exactly as it would have."""
        model, data = self._env.physics.model.ptr, self._env.physics.data.ptr
        physics = np.asarray(state["physics"], dtype=np.float64)
        size = mj_stateSize(model, INTEGRATION)
        if physics.shape != (size,):
            raise ValueError(
                f"physics state of shape {physics.shape}; {self.spec_.id} needs ({size},)"
            )
        stack = np.asarray(state["stack"], dtype=np.uint8)
        frames = (self.frame_stack, len(self.cameras), 3, self.render_size, self.render_size)
        if stack.shape != frames:
            raise ValueError(f"frame stack of shape {stack.shape}; this environment needs {frames}")
        for name in EPISODE_MODEL_FIELDS:
            getattr(model, name)[:] = state["model"][name]
        mj_setState(model, data, physics, INTEGRATION)
        # The fields derived from the state (positions, contacts, sensors), as the last
        # step's mj_step1 left them.
        mj_forward(model, data)
        self._env._step_count = state["control_steps"]
        self._env._reset_next_step = state["reset_next_step"]
        self._steps = state["frames"]
        self._frames.clear()
        self._frames.extend(stack)

    def _render(self) -> np.ndarray:
        size = self.render_size
        views = [
            self._env.physics.render(size, size, camera_id=cam).transpose(2, 0, 1)
            for cam in self.cameras
        ]
        return np.stack(views)  # (views, 3, H, W)

    def _observation(self) -> np.ndarray:
        return np.concatenate(list(self._frames), axis=1)

    @property
    def physics(self) -> mujoco.Physics:
        """The task's dm_control physics, for reading the true state (`physics.data.qpos`,
        `qvel`) or rendering other views; stepping or resetting it is the environment's."""
        return self._env.physics

    @property
    def last_frame(self) -> np.ndarray:
        """The newest rendered frame, (views, 3, H, W): what the replay stores."""
        return self._frames[-1]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        # gymnasium's `np_random`, seeded as its API asks; nothing here draws from it: the
        # episode's randomness is the task's own RandomState, seeded below and checkpointed.
        super().reset(seed=seed)
        if seed is not None:
            self._env.task.random.seed(seed)
        self._env.reset()
        self._steps = 0
        frame = self._render()
        for _ in range(self.frame_stack):
            self._frames.append(frame)
        return self._observation(), {}

    def step(self, action: np.ndarray):
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action shape {action.shape}, expected {self.action_space.shape}")
        # Scale from [-1, 1] to the task's bounds.
        scaled = self._a_low + (np.clip(action, -1.0, 1.0) + 1.0) * 0.5 * (
            self._a_high - self._a_low
        )
        reward, discount = 0.0, 1.0
        for _ in range(self.action_repeat):
            time_step = self._env.step(scaled)
            self._steps += 1
            reward += time_step.reward or 0.0
            discount *= time_step.discount
            if time_step.last():
                break
        self._frames.append(self._render())
        # dm_control ends every episode here by its time limit (discount stays 1: bootstrap);
        # a true termination has discount 0.
        done = time_step.last()
        terminated = bool(done and discount == 0.0)
        truncated = bool(done and not terminated)
        info = {"discount": discount, "frames": self._steps}
        return self._observation(), reward, terminated, truncated, info

    def close(self) -> None:
        self._env.close()
