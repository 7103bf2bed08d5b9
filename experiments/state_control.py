"""The control for the pixel agents' learning evidence: the same SAC, fed the true state.

SAC here is built from the pieces RAD and DrQ use (`algorithms/common/sac.py`) with the
settings of DrQ's `cpu` preset (batch 64, 256-unit MLPs, Adam at 1e-3, initial temperature
0.1, target update of 0.01 every 2 steps, actor update every 2 steps, 250 seed steps, one
update per agent step, the task's action repeat). Only the input differs: dm_control's
state vector instead of frames, so no encoder. If this learns a task in a budget where the
pixel agents do not, the gap at that budget is perception, not the reinforcement learning.

With `--features RUN_DIR` the same SAC reads, instead of the state, the representation that
run's critic reads (the agent's `features`: RAD's and DrQ's 50-d critic features, SMuCo's
posterior mean on centre views), computed from the frames by that run's encoder frozen at
its last checkpoint (or at its initial weights with `--initial`). Whether SAC learns from a
frozen representation as it learns from the state says whether the representation holds
what control needs, apart from how it was co-trained.

python experiments/state_control.py [--task dmc/cartpole-swingup] [--frames 50000] [--seeds 3]
    [--features RUN_DIR [--initial]]
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from agent_probe import load_agent  # noqa: E402
from dm_control import suite  # noqa: E402

from algorithms.common.sac import (  # noqa: E402
    Actor,
    DoubleQ,
    actor_loss,
    critic_loss,
    frozen,
    soft_update,
    soft_value,
    td_target,
    temperature_loss,
)
from harness.store import RunFolder  # noqa: E402
from tasks import get_task, make_env  # noqa: E402


class StateEnv:
    """dm_control with the harness's action repeat (rewards summed), state observations."""

    def __init__(self, task_id: str, seed: int) -> None:
        spec = get_task(task_id)
        self.repeat = spec.action_repeat
        self.env = suite.load(spec.domain, spec.task, task_kwargs={"random": seed})
        self.action_dim = self.env.action_spec().shape[0]

    @staticmethod
    def _state(time_step) -> np.ndarray:
        return np.concatenate([np.ravel(v) for v in time_step.observation.values()]).astype(
            np.float32
        )

    def reset(self) -> np.ndarray:
        return self._state(self.env.reset())

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool]:
        reward = 0.0
        for _ in range(self.repeat):
            time_step = self.env.step(action)
            reward += time_step.reward or 0.0
            if time_step.last():
                break
        return self._state(time_step), reward, time_step.last()


class FeatureEnv:
    """The harness's pixel environment, observed through a frozen agent's representation."""

    def __init__(self, task_id: str, seed: int, agent, cfg: dict) -> None:
        self.agent = agent
        self.repeat = cfg["train"]["action_repeat"] or get_task(task_id).action_repeat
        self.env = make_env(
            task_id,
            seed=seed,
            render_size=cfg["agent"]["render_size"],
            frame_stack=cfg["agent"]["frame_stack"],
            action_repeat=self.repeat,
        )
        self.action_dim = self.env.action_space.shape[0]

    def _features(self, obs: np.ndarray) -> np.ndarray:
        return self.agent.features(obs[None])[0].numpy()

    def reset(self) -> np.ndarray:
        return self._features(self.env.reset()[0])

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool]:
        obs, reward, terminated, truncated, _ = self.env.step(action)
        return self._features(obs), reward, terminated or truncated


def frozen_representation(run_dir: Path, task_id: str, trained: bool):
    """A maker of FeatureEnvs over `run_dir`'s agent, and the frames it had trained for."""
    cfg = RunFolder(run_dir).config()
    if cfg["task"] != task_id:
        raise SystemExit(f"--features {run_dir}: trained on {cfg['task']}, not {task_id}")
    probe = make_env(
        task_id,
        seed=0,
        render_size=cfg["agent"]["render_size"],
        frame_stack=cfg["agent"]["frame_stack"],
    )
    shape, action_dim = probe.observation_space.shape, probe.action_space.shape[0]
    agent, frames = load_agent(run_dir, shape, action_dim, trained)
    return (lambda task, seed: FeatureEnv(task, seed, agent, cfg)), frames


def run(
    task_id: str, frames: int, seed: int, eval_every: int, eval_episodes: int, make=StateEnv
) -> list:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    env, eval_env = make(task_id, seed), make(task_id, seed + 1000)
    obs = env.reset()
    dim, act_dim = obs.shape[0], env.action_dim
    actor = Actor(dim, act_dim, 256, (-10.0, 2.0))
    critic = DoubleQ(dim, act_dim, 256)
    target = copy.deepcopy(critic).requires_grad_(False)
    log_alpha = torch.tensor(math.log(0.1), requires_grad=True)
    critic_opt = torch.optim.Adam(critic.parameters(), lr=1e-3)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=1e-3)
    alpha_opt = torch.optim.Adam([log_alpha], lr=1e-3)

    steps = frames // env.repeat
    buf_obs = np.zeros((steps, dim), np.float32)
    buf_next = np.zeros_like(buf_obs)
    buf_act = np.zeros((steps, act_dim), np.float32)
    buf_rew = np.zeros((steps, 1), np.float32)

    def evaluate() -> float:
        returns = []
        for _ in range(eval_episodes):
            o, total, done = eval_env.reset(), 0.0, False
            while not done:
                with torch.no_grad():
                    mean = actor.sample(torch.as_tensor(o)[None])[2][0].numpy()
                o, r, done = eval_env.step(mean)
                total += r
            returns.append(total)
        return float(np.mean(returns))

    curve = [(0, evaluate())]
    for step in range(1, steps + 1):
        if step <= 250:
            action = rng.uniform(-1.0, 1.0, act_dim).astype(np.float32)
        else:
            with torch.no_grad():
                action = actor.sample(torch.as_tensor(obs)[None])[0][0].numpy()
        next_obs, reward, done = env.step(action)
        i = step - 1
        buf_obs[i], buf_next[i], buf_act[i], buf_rew[i] = obs, next_obs, action, reward
        obs = env.reset() if done else next_obs  # dm_control ends by time limit: bootstrap
        if step > 250:
            idx = rng.integers(0, step, 64)
            o, o2, a, r = (torch.as_tensor(b[idx]) for b in (buf_obs, buf_next, buf_act, buf_rew))
            with torch.no_grad():
                a2, log_pi2, _ = actor.sample(o2)
                v2 = soft_value(*target(o2, a2), log_pi2, log_alpha.exp())
                tq = td_target(r, torch.ones_like(r), 0.99, v2)
            loss = critic_loss(*critic(o, a), tq)
            critic_opt.zero_grad()
            loss.backward()
            critic_opt.step()
            if step % 2 == 0:
                a_new, log_pi, _ = actor.sample(o)
                with frozen(critic):
                    q1, q2 = critic(o, a_new)
                a_loss = actor_loss(q1, q2, log_pi, log_alpha.exp().detach())
                actor_opt.zero_grad()
                a_loss.backward()
                actor_opt.step()
                t_loss = temperature_loss(log_alpha, log_pi, -float(act_dim))
                alpha_opt.zero_grad()
                t_loss.backward()
                alpha_opt.step()
                soft_update(critic, target, 0.01)
        if (step * env.repeat) % eval_every == 0:
            curve.append((step * env.repeat, evaluate()))
            print(f"  seed {seed}, {curve[-1][0]:,} frames: {curve[-1][1]:.0f}", flush=True)
    return curve


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--task", default="dmc/cartpole-swingup")
    p.add_argument("--frames", type=int, default=50_000)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--eval-every", type=int, default=10_000)
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument(
        "--features", type=Path, help="a run folder: SAC reads its frozen representation"
    )
    p.add_argument("--initial", action="store_true", help="with --features: its initial weights")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    make, source = StateEnv, "the state"
    if args.features:
        needed = ["config.json"] + ([] if args.initial else ["checkpoint.pt"])
        missing = [name for name in needed if not (args.features / name).is_file()]
        if missing:
            p.error(f"--features {args.features}: no {' or '.join(missing)}; give a run folder")
        make, frames = frozen_representation(args.features, args.task, not args.initial)
        source = f"the frozen representation of {args.features}"
        source += f" at {frames:,} frames" if frames else ""
    elif args.initial:
        p.error("--initial needs --features")
    curves, start = [], time.perf_counter()
    for seed in range(args.seeds):
        curves.append(run(args.task, args.frames, seed, args.eval_every, args.eval_episodes, make))
    print(f"{args.task}: SAC from {source}, DrQ's cpu-preset SAC settings, {args.seeds} seeds")
    print("| frames | mean ± std over seeds | per seed |\n|---:|---:|---|")
    for k, (frame, _) in enumerate(curves[0]):
        r = np.array([c[k][1] for c in curves])
        spread = r.std(ddof=1) if len(r) > 1 else 0.0
        per_seed = ", ".join(f"{x:.0f}" for x in r)
        print(f"| {frame:,} | {r.mean():.0f} ± {spread:.0f} | {per_seed} |")
    print(f"({time.perf_counter() - start:.0f} s on {args.threads} thread(s))")


if __name__ == "__main__":
    main()
