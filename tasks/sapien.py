"""SAPIEN's basic manipulation task from pixels, in the paper's four view settings (docs/sapien.md).

The scene is ManiSkill3's `PickCube-v1` (a Panda arm, a 4 cm red cube and a green goal sphere
on a table) with two changes: the goal is drawn in every camera, and the cameras are those of
one view setting, from the upward (u), horizontal (h) and diagonal (d) poses below. The
wrapper steps it on the CPU simulator for 100 control steps per episode (success does not end
one), renders every camera of the setting and stacks frames per camera: observations are uint8
arrays (views, 3 * frame_stack, H, W), the layout of `tasks.dmc`.
"""

from __future__ import annotations

from collections import deque

import gymnasium as gym
import numpy as np
import sapien
from mani_skill.envs.tasks.tabletop.pick_cube import PickCubeEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.registration import register_env

from tasks.spec import TaskSpec

ENV_ID = "SmucoBasicManipulation-v1"
"""The ManiSkill id this module registers its scene under (without a time limit: the episode's
length is the task table's `episode_frames`, counted by `SapienEnv`)."""
CONTROL_MODE = "pd_joint_delta_pos"
"""The Panda's default controller (ManiSkill's `agents/robots/panda/panda.py`): 7 arm joint
position deltas and one gripper target, 8 actions in [-1, 1]."""
FOV = np.pi / 2
"""Every camera's field of view, PickCube-v1's own."""

# Camera poses as (eye, target, up) for `sapien_utils.look_at`, in metres, in the table's frame:
# its surface is z = 0, the robot's base stands at x = -0.615 and the cube and goal start in
# the square |x|, |y| <= 0.1 (the goal up to 0.32 m above the table). `up` is the direction the
# image's top leans to; a camera looking straight down needs one other than +z, for look_at's
# rotation is degenerate when the view is parallel to `up`.
CAMERA_POSES: dict[str, tuple[tuple[float, float, float], ...]] = {
    # u: above the workspace, 0.5 m up and 0.25 m in front of it, looking down at its centre;
    # the image's top leans to +x, away from the robot, which stands at the image's bottom.
    "u": ((0.25, 0.0, 0.5), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)),
    # h: beside the workspace at 0.12 m, looking across the table along +y, the robot at left.
    "h": ((0.0, -0.45, 0.12), (0.0, 0.0, 0.12), (0.0, 0.0, 1.0)),
    # d: in front of the workspace and to its side, 0.35 m up, looking down at its centre.
    "d": ((0.3, -0.3, 0.35), (-0.05, 0.0, 0.1), (0.0, 0.0, 1.0)),
}
"""The upward, horizontal and diagonal cameras (Figure 4's caption names them, not their
poses: these are ours, drawn in docs/sapien-views.png)."""
CAMERAS = tuple(CAMERA_POSES)
"""Every camera, in the order observations stack them: u, h, d."""


def camera_pose(uid: str) -> sapien.Pose:
    """Camera `uid`'s pose in the world, from `CAMERA_POSES`."""
    eye, target, up = CAMERA_POSES[uid]
    return sapien_utils.look_at(eye=eye, target=target, up=up).sp


@register_env(ENV_ID)
class BasicManipulationEnv(PickCubeEnv):
    """PickCube-v1 (Panda) with its goal sphere visible and the cameras of one view setting."""

    def __init__(self, *args, cameras: tuple[str, ...] = CAMERAS, image_size: int = 84, **kwargs):
        self.camera_uids = tuple(cameras)
        self.image_size = image_size
        super().__init__(*args, robot_uids="panda", **kwargs)

    @property
    def _default_sensor_configs(self):
        size = self.image_size
        return [CameraConfig(uid, camera_pose(uid), size, size, FOV) for uid in self.camera_uids]

    def _load_scene(self, options: dict):
        super()._load_scene(options)
        # PickCube-v1 hides its goal from every sensor; a pixel agent must see where to go.
        self._hidden_objects.remove(self.goal_site)


def render_backend() -> str:
    """SAPIEN renders on a CUDA GPU's Vulkan where there is one, else on the CPU (lavapipe)."""
    try:
        sapien.Device("cuda")
    except RuntimeError:
        return "cpu"
    return "gpu"


class SapienEnv(gym.Env):
    """A gymnasium pixel environment around the basic manipulation task in one view setting."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        spec: TaskSpec,
        *,
        seed: int,
        render_size: int,
        frame_stack: int,
        action_repeat: int,
    ) -> None:
        spec.check_action_repeat(action_repeat)
        self.spec_ = spec
        self.render_size = render_size
        self.frame_stack = frame_stack
        self.action_repeat = action_repeat
        self.cameras = spec.cameras
        self._env = BasicManipulationEnv(
            cameras=self.cameras,
            image_size=render_size,
            obs_mode="rgb",
            reward_mode="dense",
            control_mode=CONTROL_MODE,
            sim_backend="cpu",
            render_backend=render_backend(),
        )
        # The episode seeds come from this generator, never from torch's global one (which
        # PickCube-v1 draws the cube and goal from when a reset passes no seed).
        self.np_random = np.random.default_rng(seed)
        self._steps = 0
        self._episode_seed = 0
        self._actions: list[np.ndarray] = []
        self._frames: deque[np.ndarray] = deque(maxlen=frame_stack)
        shape = (len(self.cameras), 3 * frame_stack, render_size, render_size)
        self.observation_space = gym.spaces.Box(0, 255, shape=shape, dtype=np.uint8)
        space = self._env.single_action_space
        assert np.all(space.low == -1.0) and np.all(space.high == 1.0), (space.low, space.high)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=space.shape, dtype=np.float32)
        self._action_dim = space.shape[0]

    # -- the random state of the task, saved in checkpoints so resets stay reproducible
    def get_rng_state(self) -> dict:
        """The episode-seed generator's state: a dict of str and int, for weights_only loading."""
        return self.np_random.bit_generator.state

    def set_rng_state(self, state: dict) -> None:
        self.np_random.bit_generator.state = state

    # -- the episode in progress, saved in a checkpoint taken mid-episode
    def get_state(self) -> dict:
        """Everything the rest of the episode depends on but the seed generator
        (`get_rng_state`), as numpy arrays and plain values: the episode's seed and the actions
        taken since its reset (one per control step), the frame stack and the frame count.

        PhysX keeps contact and solver caches that ManiSkill's state dict of the scene leaves
        out: set from that dict, a scene goes on within 1e-6 of the original, not exactly. A
        scene reset with the episode's seed and driven by the same actions goes on exactly
        (tests/test_sapien.py checks both that and that it does not depend on the episodes
        before it)."""
        return {
            "episode_seed": self._episode_seed,
            "actions": np.array(self._actions, dtype=np.float32).reshape(-1, self._action_dim),
            "frames": self._steps,
            "stack": np.stack(self._frames),
        }

    def set_state(self, state: dict) -> None:
        """The inverse of `get_state`, on an environment of the same task: the episode goes on
        from there exactly as it would have."""
        stack = np.asarray(state["stack"], dtype=np.uint8)
        frames = (self.frame_stack, len(self.cameras), 3, self.render_size, self.render_size)
        if stack.shape != frames:
            raise ValueError(f"frame stack of shape {stack.shape}; this environment needs {frames}")
        actions = np.asarray(state["actions"], dtype=np.float32)
        if actions.shape != (state["frames"], self._action_dim):
            raise ValueError(
                f"actions of shape {actions.shape}; {state['frames']} frames need "
                f"({state['frames']}, {self._action_dim})"
            )
        self._env.reset(seed=state["episode_seed"])
        for action in actions:
            # The physics of ManiSkill's `step` without its rendering, reward and observation
            # (none of which changes the scene): ManiSkill 3.0.1's own per-step method.
            self._env._step_action(action)
        self._episode_seed = state["episode_seed"]
        self._actions = list(actions)
        self._steps = state["frames"]
        self._frames.clear()
        self._frames.extend(stack)

    def _frame(self, obs: dict) -> np.ndarray:
        """(views, 3, H, W) from ManiSkill's batched (1, H, W, 3) images, in camera order."""
        images = [obs["sensor_data"][uid]["rgb"][0].cpu().numpy() for uid in self.cameras]
        return np.stack(images).transpose(0, 3, 1, 2)

    def _observation(self) -> np.ndarray:
        return np.concatenate(list(self._frames), axis=1)

    @property
    def maniskill(self) -> BasicManipulationEnv:
        """The ManiSkill scene, for reading the true state (`cube.pose`, `goal_site.pose`,
        `agent.robot`) or placing objects by hand; stepping or resetting it is the wrapper's."""
        return self._env

    @property
    def last_frame(self) -> np.ndarray:
        """The newest rendered frame, (views, 3, H, W): what the replay stores."""
        return self._frames[-1]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)  # reseeds np_random when given a seed
        self._episode_seed = int(self.np_random.integers(2**31))
        obs, _ = self._env.reset(seed=self._episode_seed)
        self._steps = 0
        self._actions = []
        frame = self._frame(obs)
        for _ in range(self.frame_stack):
            self._frames.append(frame)
        return self._observation(), {}

    def step(self, action: np.ndarray):
        action = np.asarray(action, dtype=np.float32)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action shape {action.shape}, expected {self.action_space.shape}")
        action = np.clip(action, -1.0, 1.0)
        reward = 0.0
        for _ in range(self.action_repeat):
            obs, r, _, _, info = self._env.step(action)
            self._actions.append(action)
            self._steps += 1
            reward += float(r[0])
            if self._steps == self.spec_.episode_frames:
                break
        self._frames.append(self._frame(obs))
        # The episode ends by its time limit only (bootstrapped: discount 1); ManiSkill's own
        # termination at success is ignored.
        truncated = self._steps == self.spec_.episode_frames
        info = {"discount": 1.0, "frames": self._steps, "success": bool(info["success"][0])}
        return self._observation(), reward, False, truncated, info

    def close(self) -> None:
        self._env.close()
