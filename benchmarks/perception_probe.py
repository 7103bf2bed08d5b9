"""How quickly the pixel encoder can learn cartpole's state from frames, given the answer.

A supervised probe of the conv trunk and head that RAD and DrQ train with their critics:
frames of cartpole-swingup under uniform random actions (the task's action repeat, a stack
of 3), regressed with a linear read-out onto the physical state (cart position, cosine and
sine of the pole angle, cart velocity, pole angular velocity), Adam at 1e-3, batches of 64
under DrQ's random shift. The R^2 on held-out episodes after each number of steps says how
much of the state, and which parts, this encoder can take from pixels at that cost, with a
far stronger signal than a critic's TD error.

python benchmarks/perception_probe.py [--size 48] [--layers 2] [--steps 250,500,1000,2000]
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch import nn  # noqa: E402

from algorithms.common.augment import random_shift  # noqa: E402
from algorithms.common.encoder import ConvTrunk, Head  # noqa: E402
from tasks import make_env  # noqa: E402

QUANTITIES = ("cart x", "cos angle", "sin angle", "cart vel", "angular vel")


def collect(episodes: int, size: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frame stacks (n, 9, size, size), states (n, 5) and the episode of each row."""
    env = make_env("dmc/cartpole-swingup", seed=seed, render_size=size, frame_stack=3)
    physics = env._env.physics
    rng = np.random.default_rng(seed)
    frames, states, episode = [], [], []
    for k in range(episodes):
        env.reset()
        done = False
        while not done:
            obs, _, terminated, truncated, _ = env.step(rng.uniform(-1.0, 1.0, 1))
            done = terminated or truncated
            qpos, qvel = physics.data.qpos, physics.data.qvel
            frames.append(obs[0])
            states.append([qpos[0], np.cos(qpos[1]), np.sin(qpos[1]), qvel[0], qvel[1]])
            episode.append(k)
    return np.stack(frames), np.array(states, np.float32), np.array(episode)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--size", type=int, default=48, help="render size in pixels")
    p.add_argument("--layers", type=int, default=2, help="conv layers of the trunk")
    p.add_argument("--episodes", type=int, default=24, help="episodes collected, 1/5 held out")
    p.add_argument("--steps", default="250,500,1000,2000")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    checkpoints = sorted(int(s) for s in args.steps.split(","))

    frames, states, episode = collect(args.episodes, args.size, args.seed)
    held_out = episode >= args.episodes - args.episodes // 5
    x_train, x_test = torch.as_tensor(frames[~held_out]), torch.as_tensor(frames[held_out])
    scale = states[~held_out].std(0)
    y_train = torch.as_tensor(states[~held_out] / scale)
    y_test = torch.as_tensor(states[held_out] / scale)

    trunk = ConvTrunk(tuple(frames.shape[1:]), args.layers, 32)
    head = Head(trunk.out_dim, 50)
    readout = nn.Linear(50, len(QUANTITIES))
    params = [*trunk.parameters(), *head.parameters(), *readout.parameters()]
    opt = torch.optim.Adam(params, lr=1e-3)
    gen = torch.Generator().manual_seed(args.seed)

    print(
        f"cartpole-swingup, {args.size} px, {args.layers}-layer trunk: {len(x_train)} train / "
        f"{len(x_test)} held-out frame stacks; held-out R^2 per quantity"
    )
    print("| steps | " + " | ".join(QUANTITIES) + " |")
    print("|---:|" + "---:|" * len(QUANTITIES))
    for step in range(1, checkpoints[-1] + 1):
        idx = torch.randint(len(x_train), (64,), generator=gen)
        pred = readout(head(trunk(random_shift(x_train[idx], 4, gen))))
        loss = (pred - y_train[idx]).pow(2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if step in checkpoints:
            with torch.no_grad():
                err = (readout(head(trunk(x_test))) - y_test).pow(2).mean(0)
            r2 = 1.0 - err / y_test.var(0)
            cells = " | ".join(f"{v:.2f}" for v in r2.tolist())
            print(f"| {step} | {cells} |", flush=True)


if __name__ == "__main__":
    main()
