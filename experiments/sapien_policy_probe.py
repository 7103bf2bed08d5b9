"""What a trained SAPIEN policy does with the arm: how near the hand comes to the cube, and
whether it grasps it, beside the zero action (the arm held still where it starts).

For each run folder given (a run on a `sapien/basic_manipulation-*` task, with its checkpoint),
the agent is rebuilt from its `config.json` and last checkpoint and plays episodes with its
mean action, episode k reset with seed `--seed * 1000 + k` (random_policy.py's). At every
step the true state gives the distance between the TCP (the point between the fingers) and the
cube's centre, and whether the fingers grasp the cube. The reward's reaching term,
1 - tanh(5 d), pays 0.31 a step at the 17 cm where the arm starts.

python experiments/sapien_policy_probe.py RUN_DIR [RUN_DIR ...] [--episodes 10] [--seed 0]
"""

from __future__ import annotations

import argparse
import functools
from pathlib import Path

import numpy as np
import torch
from agent_probe import load_agent  # experiments/ is this script's folder

from harness.store import RunFolder
from tasks import make_env


def play(env, act, episodes: int, seed: int) -> dict[str, float]:
    """Episodes under `act(obs)`: the mean return, the TCP-cube distance's mean, median and
    minimum over every step (metres), the share of steps grasping and of episodes succeeding at
    their last step."""
    returns, distance, grasped, success = [], [], [], []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed * 1000 + k)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(act(obs))
            total += reward
            done = terminated or truncated
            scene = env.maniskill
            distance.append(float((scene.agent.tcp.pose.p - scene.cube.pose.p).norm()))
            grasped.append(bool(scene.agent.is_grasping(scene.cube)[0]))
        returns.append(total)
        success.append(bool(info["success"]))
    d = np.array(distance)
    return {
        "return": float(np.mean(returns)),
        "mean d": float(d.mean()),
        "median d": float(np.median(d)),
        "min d": float(d.min()),
        "grasping": float(np.mean(grasped)),
        "success": float(np.mean(success)),
    }


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    torch.set_num_threads(1)
    print(
        "| policy | frames | mean return | TCP-cube mean, median, min (cm) "
        "| steps grasping | success at the end |\n|---|---:|---:|---:|---:|---:|"
    )
    for i, run in enumerate(args.runs):
        cfg = RunFolder(run).config()
        size, stack = cfg["agent"]["render_size"], cfg["agent"]["frame_stack"]
        env = make_env(cfg["task"], seed=0, render_size=size, frame_stack=stack)
        shape, action_dim = env.observation_space.shape, env.action_space.shape[0]
        agent, frames = load_agent(run, shape, action_dim, trained=True)
        trained = play(env, functools.partial(agent.act, sample=False), args.episodes, args.seed)
        rows = [(f"{cfg['algo']} seed {cfg['seed']}", frames, trained)]
        if i == 0:
            zero = np.zeros(action_dim, dtype=np.float32)
            rows.append(
                ("zero action", 0, play(env, lambda _, a=zero: a, args.episodes, args.seed))
            )
        for name, at, r in rows:
            print(
                f"| {name} | {at} | {r['return']:.1f} | {100 * r['mean d']:.1f}, "
                f"{100 * r['median d']:.1f}, {100 * r['min d']:.1f} | {r['grasping']:.3f} "
                f"| {r['success']:.2f} |",
                flush=True,
            )
        env.close()


if __name__ == "__main__":
    main()
