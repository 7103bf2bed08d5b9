"""How quickly the pixel encoder can learn cartpole's state from frames, given the answer.

A supervised probe of the conv trunk and head that RAD and DrQ train with their critics:
frames of cartpole-swingup under uniform random actions (the task's action repeat, a stack
of 3), regressed with a linear read-out onto the physical state (cart position, cosine and
sine of the pole angle, cart velocity, pole angular velocity), Adam at 1e-3, batches of 64
under DrQ's random shift. The R^2 on held-out episodes after each number of steps says how
much of the state, and which parts, this encoder can take from pixels at that cost, with a
far stronger signal than a critic's TD error.

`--encoder smuco` probes one of SMuCo's view encoders instead (Appendix A.2: three stride-2
convolutions, a 2048-unit layer, the 64-d posterior mean read out), on random `--view`-px
crops of the `--size`-px render in training and the centre crop held out, as the agent
trains and acts.

python experiments/perception_probe.py [--size 48] [--layers 2] [--steps 250,500,1000,2000]
python experiments/perception_probe.py --encoder smuco --size 40 --view 32
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch import nn  # noqa: E402

from algorithms.common.augment import center_crop, random_crop, random_shift  # noqa: E402
from algorithms.common.encoder import ConvTrunk, Head  # noqa: E402
from algorithms.smuco.agent import SMuCoConfig  # noqa: E402
from algorithms.smuco.model import ViewEncoder  # noqa: E402
from tasks import make_env  # noqa: E402

QUANTITIES = ("cart x", "cos angle", "sin angle", "cart vel", "angular vel")


def collect(episodes: int, size: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frame stacks (n, 9, size, size), states (n, 5) and the episode of each row."""
    env = make_env("dmc/cartpole-swingup", seed=seed, render_size=size, frame_stack=3)
    physics = env.physics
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
    p.add_argument(
        "--encoder",
        choices=("trunk", "smuco"),
        default="trunk",
        help="RAD's and DrQ's trunk and head, or one SMuCo view encoder",
    )
    p.add_argument("--view", type=int, default=32, help="SMuCo's view (crop) size in pixels")
    p.add_argument("--episodes", type=int, default=24, help="episodes collected, 1/5 held out")
    p.add_argument("--steps", default="250,500,1000,2000")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    if args.encoder == "smuco" and not 0 < args.view <= args.size:
        p.error(f"--view {args.view} must lie in 1..--size ({args.size})")
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    checkpoints = sorted(int(s) for s in args.steps.split(","))

    frames, states, episode = collect(args.episodes, args.size, args.seed)
    held_out = episode >= args.episodes - args.episodes // 5
    x_train, x_test = torch.as_tensor(frames[~held_out]), torch.as_tensor(frames[held_out])
    scale = states[~held_out].std(0)
    y_train = torch.as_tensor(states[~held_out] / scale)
    y_test = torch.as_tensor(states[held_out] / scale)

    gen = torch.Generator().manual_seed(args.seed)
    if args.encoder == "smuco":
        cfg = SMuCoConfig()
        view_shape = (frames.shape[1], args.view, args.view)
        encoder = ViewEncoder(
            view_shape, cfg.latent_dim, cfg.encoder_fc_dim, cfg.num_filters, cfg.min_var
        )

        def represent(x: torch.Tensor) -> torch.Tensor:
            return encoder(x.float()).mean

        def augment(x: torch.Tensor) -> torch.Tensor:
            return random_crop(x, args.view, gen)

        x_test = center_crop(x_test, args.view)
        width, name = cfg.latent_dim, f"SMuCo view encoder on {args.view}-px crops"
    else:
        trunk = ConvTrunk(tuple(frames.shape[1:]), args.layers, 32)
        encoder = nn.Sequential(trunk, Head(trunk.out_dim, 50))
        represent = encoder

        def augment(x: torch.Tensor) -> torch.Tensor:
            return random_shift(x, 4, gen)

        width, name = 50, f"{args.layers}-layer trunk"
    readout = nn.Linear(width, len(QUANTITIES))
    opt = torch.optim.Adam([*encoder.parameters(), *readout.parameters()], lr=1e-3)

    print(
        f"cartpole-swingup, {args.size} px, {name}: {len(x_train)} train / "
        f"{len(x_test)} held-out frame stacks; held-out R^2 per quantity"
    )
    print("| steps | " + " | ".join(QUANTITIES) + " |")
    print("|---:|" + "---:|" * len(QUANTITIES))
    for step in range(1, checkpoints[-1] + 1):
        idx = torch.randint(len(x_train), (64,), generator=gen)
        pred = readout(represent(augment(x_train[idx])))
        loss = (pred - y_train[idx]).pow(2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if step in checkpoints:
            with torch.no_grad():
                err = (readout(represent(x_test)) - y_test).pow(2).mean(0)
            r2 = 1.0 - err / y_test.var(0)
            cells = " | ".join(f"{v:.2f}" for v in r2.tolist())
            print(f"| {step} | {cells} |", flush=True)


if __name__ == "__main__":
    main()
