"""What SMuCo's objective (Eq. 8) alone teaches its encoders about cartpole's state.

One behaviour policy (the stochastic policy of a trained run, by default DrQ) plays
cartpole-swingup episodes; every frame is rendered at the SMuCo configuration's render
size and stored in a replay. SMuCo's representation model (encoders, decoders, prior) is
then trained on sequences from that replay with Eq. 8 only, no RL, exactly as the agent's
`update_representation` trains it, and at each of `--steps` a ridge read-out of the joint
posterior's mean (on centre views, so the read-out sees no crop noise) predicts the
physical state, scored by R^2 on held-out episodes (folds of whole episodes). This
separates what the objective and the view settings let the encoder carry from what the
co-trained SAC does with it; each `--set` is one configuration, compared on the same frames.

python benchmarks/smuco_rep_probe.py --set render_size=56,view_size=48 --set use_rec=false \
    --steps 500,1000,2000,4000
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from agent_probe import QUANTITIES, TASK, cross_validated, load_agent  # noqa: E402

from algorithms.common.augment import center_crop  # noqa: E402
from algorithms.common.replay import Replay  # noqa: E402
from algorithms.smuco.agent import PRESETS, SMuCoAgent, SMuCoConfig  # noqa: E402
from tasks import make_env  # noqa: E402

DEFAULT_BEHAVIOUR = Path("results/validation-cpu-300k/drq/dmc/cartpole-swingup/seed_2")


def parse_set(text: str) -> dict:
    """'a=1,b=false' -> overrides of the SMuCo cpu preset, typed by the config's fields."""
    types = {f.name: f.type for f in dataclasses.fields(SMuCoConfig)}
    out: dict = {}
    for item in filter(None, text.split(",")):
        key, _, value = item.partition("=")
        if key not in types:
            raise SystemExit(f"--set {key}: not a SMuCo config field; valid: {', '.join(types)}")
        kind = types[key]
        if kind in ("bool", bool):
            out[key] = value.lower() in ("1", "true", "yes")
        elif kind in ("int", int):
            out[key] = int(value)
        elif kind in ("float", float):
            out[key] = float(value)
        else:
            out[key] = value
    return out


def play(behaviour: Path, sizes: set[int], episodes: int, seed: int):
    """Episodes under the behaviour run's stochastic policy: per render size, the single
    frames (steps + 1 per episode); and actions, rewards, states (qpos, qvel) per step."""
    cfg = json.loads((behaviour / "config.json").read_text())
    stack = cfg["agent"]["frame_stack"]
    env = make_env(
        cfg["task"],
        seed=seed,
        render_size=cfg["agent"]["render_size"],
        frame_stack=stack,
        action_repeat=cfg["train"]["action_repeat"] or None,
    )
    actor, _ = load_agent(behaviour, env.observation_space.shape, env.action_space.shape[0], True)
    physics = env._env.physics
    out = []
    for _ in range(episodes):
        obs, _ = env.reset()
        ep = {"frames": {s: [] for s in sizes}, "action": [], "reward": [], "state": []}
        done = False
        while True:
            for s in sizes:
                ep["frames"][s].append(physics.render(s, s, camera_id=0).transpose(2, 0, 1)[None])
            if done:
                break
            qpos, qvel = physics.data.qpos, physics.data.qvel
            ep["state"].append([qpos[0], np.cos(qpos[1]), np.sin(qpos[1]), qvel[0], qvel[1]])
            action = actor.act(obs, sample=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            ep["action"].append(action)
            ep["reward"].append(reward)
            done = terminated or truncated
        out.append(ep)
    return out, env.action_space.shape[0]


def fill_replay(episodes, size: int, frame_stack: int, action_dim: int, seed: int) -> Replay:
    steps = max(len(ep["action"]) for ep in episodes)
    replay = Replay(10**7, frame_stack, steps, action_dim, seed)
    for ep in episodes:
        frames = ep["frames"][size]
        replay.start_episode(frames[0])
        for t, (a, r) in enumerate(zip(ep["action"], ep["reward"], strict=True)):
            replay.add(a, r, 1.0, frames[t + 1], t == len(ep["action"]) - 1)
    return replay


@torch.no_grad()
def posterior_means(agent: SMuCoAgent, replay: Replay) -> torch.Tensor:
    """The joint posterior's mean on centre views of every step's observation."""
    out = []
    for ep in replay.episodes:
        obs = torch.as_tensor(replay._stack(ep, np.arange(ep.length)))
        views = center_crop(
            obs[:, torch.arange(agent.cfg.num_views) % obs.shape[1]].float(), agent.cfg.view_size
        )
        out.append(agent.model.posterior(views).mean)
    return torch.cat(out).double()


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--set", action="append", default=[], help="a configuration: k=v,k=v")
    p.add_argument("--steps", default="500,1000,2000,4000")
    p.add_argument("--behaviour", type=Path, default=DEFAULT_BEHAVIOUR)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--folds", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--start-from", type=Path, help="a SMuCo run: start from its checkpoint")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    checkpoints = sorted(int(s) for s in args.steps.split(","))
    base = PRESETS["cpu"]
    if args.start_from:
        base = json.loads((args.start_from / "config.json").read_text())["agent"]
    configs = [base | parse_set(s) for s in (args.set or [""])]
    cfgs = [SMuCoConfig(**c) for c in configs]
    t0 = time.time()
    episodes, action_dim = play(
        args.behaviour, {c.render_size for c in cfgs}, args.episodes, args.seed
    )
    states = torch.tensor([s for ep in episodes for s in ep["state"]], dtype=torch.float64)
    ep_index = np.concatenate([np.full(len(ep["action"]), k) for k, ep in enumerate(episodes)])
    print(
        f"{len(states)} steps of {args.episodes} {TASK} episodes under {args.behaviour} "
        f"(return {np.mean([sum(ep['reward']) for ep in episodes]):.0f}), "
        f"{time.time() - t0:.0f} s; ridge R^2 of the posterior mean, held-out episodes"
    )
    print("| config | steps | s/step | " + " | ".join(QUANTITIES) + " |")
    print("|---|---:|---:|" + "---:|" * len(QUANTITIES))
    for text, cfg in zip(args.set or ["(cpu preset)"], cfgs, strict=True):
        replay = fill_replay(episodes, cfg.render_size, cfg.frame_stack, action_dim, args.seed)
        torch.manual_seed(args.seed)
        shape = replay._stack(replay.episodes[0], np.arange(1)).shape[1:]
        agent = SMuCoAgent(cfg, shape, action_dim, torch.device("cpu"))
        if args.start_from:
            ckpt = torch.load(
                args.start_from / "checkpoint.pt", map_location="cpu", weights_only=False
            )
            agent.load_state_dict(ckpt["agent"])
        done, t0 = 0, time.time()
        for target in [0, *checkpoints]:
            while done < target:
                batch = replay.sample_sequences(cfg.batch_size, cfg.seq_len)
                views = agent.sequence_views(torch.as_tensor(batch["obs"]))
                agent.update_representation(views, torch.as_tensor(batch["action"]))
                done += 1
            x = posterior_means(agent, replay)
            linear, _ = cross_validated(x, states, ep_index, args.folds, 1.0, args.seed)
            cells = " | ".join(f"{v:.2f}" for v in linear.tolist())
            rate = (time.time() - t0) / max(done, 1)
            print(f"| {text} | {done} | {rate:.3f} | {cells} |", flush=True)


if __name__ == "__main__":
    main()
