"""Evaluation return of a scripted pick-and-place policy on SAPIEN, the ceiling the learning
evidence is read against (the random policy, experiments/random_policy.py, is the floor).

python experiments/scripted_policy.py [--task sapien/basic_manipulation-uh] [--episodes 20]
    [--seed 0] [--out CSV]

Not a learner, and it sees no pixels: every step it reads the true state of the scene (the
cube's pose, the goal's position, the TCP's pose and the arm's joint positions) and moves the
TCP through four phases: above the cube with the gripper open and its fingers turned to the
cube's faces, down to it, closed on it, and to the goal, where it holds still. Each step's
desired TCP pose becomes joint targets by inverse kinematics (SAPIEN's pinocchio model of the
arm) and those become `pd_joint_delta_pos` actions. The output is random_policy.py's: one CSV
row per episode (task, episode, return), the returns' statistics and the success rates.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import sapien
from random_policy import report  # experiments/ is this script's folder

from tasks import make_env

ABOVE = 0.05
"""How high above the cube's centre the TCP goes before descending, in metres."""
STEP = 0.1
"""The furthest the TCP is asked to move in one control step, in metres. The arm covers about
half of what it is asked each step (the PD drive lags its target), and an action's joint
change is at most 0.1 rad: far moves run at the joints' limit, near ones converge."""
DELTA = 0.1
"""The controller's largest joint change per step, in radians (an action of 1)."""
ARM = np.array([1] * 7 + [0] * 2)
"""The joints inverse kinematics may move: the arm's 7, not the fingers."""


def grasp_yaw(cube_q: np.ndarray, tcp_rotation: np.ndarray) -> float:
    """The direction the fingers close along, in the table's plane: a normal of one of the
    cube's side faces, the one nearest the fingers' present direction (the TCP's y axis)."""
    w, _, _, z = cube_q
    cube = 2 * np.arctan2(z, w)  # the cube only turns about z (until it is touched)
    now = np.arctan2(tcp_rotation[1, 1], tcp_rotation[0, 1])
    # Faces repeat every quarter turn: turn the fingers by at most 45 degrees.
    return now + (cube - now + np.pi / 4) % (np.pi / 2) - np.pi / 4


def tcp_pose(position: np.ndarray, yaw: float) -> sapien.Pose:
    """The TCP pointing down (its z axis along -z), its fingers closing along `yaw`."""
    y = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    frame = np.eye(4)
    frame[:3, :3] = np.stack([np.cross(y, z), y, z], axis=1)
    frame[:3, 3] = position
    return sapien.Pose(frame)


class ScriptedPolicy:
    """One episode's phases: reach (above the cube), descend, close, carry (to the goal, where it
    holds still); back to reach if the cube leaves the hand."""

    def __init__(self, env) -> None:
        self.scene = env.maniskill
        robot = self.scene.agent.robot._objs[0]  # the SAPIEN articulation under ManiSkill's
        self.model = robot.create_pinocchio_model()
        self.tcp = self.scene.agent.tcp._objs[0].index
        self.to_base = robot.get_root_pose().inv()  # IK takes poses in the robot's base frame
        self.phase, self.closing, self.yaw = "reach", 0, 0.0

    def __call__(self) -> np.ndarray:
        """The action for the scene's present state."""
        s = self.scene
        cube, cube_q = s.cube.pose.p[0].numpy(), s.cube.pose.q[0].numpy()
        goal = s.goal_site.pose.p[0].numpy()
        frame = s.agent.tcp.pose.to_transformation_matrix()[0].numpy()
        tcp, qpos = frame[:3, 3], s.agent.robot.get_qpos()[0].numpy()
        above = cube + [0.0, 0.0, ABOVE]
        if self.phase in ("close", "carry") and np.linalg.norm(cube - tcp) > 0.03:
            self.phase, self.closing = "reach", 0  # dropped or missed: open and try again
        if self.phase == "reach" and np.linalg.norm(above - tcp) < 0.02:
            self.phase = "descend"
        if self.phase == "descend" and np.linalg.norm(cube - tcp) < 0.01:
            self.phase = "close"
        if self.phase == "close":
            self.closing += 1
            if self.closing > 1 and s.agent.is_grasping(s.cube)[0]:
                self.phase = "carry"
        if self.phase in ("reach", "descend"):
            self.yaw = grasp_yaw(cube_q, frame[:3, :3])
        if self.phase == "reach":
            target = above
        elif self.phase == "carry":
            # Where the TCP must be for the cube (wherever it sits in the hand) to be at the goal.
            target = tcp + goal - cube
        else:
            target = cube
        move = target - tcp
        move *= min(1.0, STEP / max(np.linalg.norm(move), 1e-9))
        pose = self.to_base * tcp_pose(tcp + move, self.yaw)
        q, _, _ = self.model.compute_inverse_kinematics(
            self.tcp, pose, initial_qpos=qpos, active_qmask=ARM, max_iterations=100
        )
        # The controller's targets are relative to the joints' present positions.
        delta = np.clip((q[:7] - qpos[:7]) / DELTA, -1.0, 1.0)
        gripper = 1.0 if self.phase in ("reach", "descend") else -1.0  # open, closed
        return np.append(delta, gripper).astype(np.float32)


def episode(env, seed: int) -> tuple[float, list[bool]]:
    """One episode reset with `seed`: its return and each step's success."""
    env.reset(seed=seed)
    policy = ScriptedPolicy(env)
    total, done, success = 0.0, False, []
    while not done:
        _, reward, terminated, truncated, info = env.step(policy())
        total += reward
        done = terminated or truncated
        success.append(info["success"])
    return total, success


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--task", default="sapien/basic_manipulation-uh")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, help="CSV of the episode returns (task, episode, return)")
    args = p.parse_args()
    env = make_env(args.task, seed=args.seed, render_size=16, frame_stack=1)
    returns, once, at_end = [], [], []
    for k in range(args.episodes):
        total, success = episode(env, args.seed * 1000 + k)
        returns.append(total)
        once.append(any(success))
        at_end.append(success[-1])
    report(args.task, "scripted", returns, once, at_end, args.out)


if __name__ == "__main__":
    main()
