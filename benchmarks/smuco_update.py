"""SMuCo update time and images per second as the views V and the sequence length T grow,
against the bare forward-backward of one view encoder plus decoder on the same images, in the
same run, for each named reading asked for.

python benchmarks/smuco_update.py [--views 1,2,5,10] [--seq-lens 1,5,10] [--batch 8]
                                  [--view-size 64] [--render-size 0] [--threads 1]
                                  [--device auto]
                                  [--readings default,literal,drq] [--reps 2]

One SMuCo update (Algorithm 1, lines 12-15) encodes the B (T+1) V views of Eq. 8 and decodes
B T V of them, with gradient; SAC then encodes the V views of its N transitions' next
observations (K crops each, forward only, through the target encoders when there are any)
and of the observations themselves (M crops, with gradient when the critic trains the
encoders), N = B T with sac_transitions='all'. The bare baseline pushes exactly those images
through one ViewEncoder (and the Eq. 8 share through one ViewDecoder), forward and backward
where the update takes a gradient, with no optimizer, views, fusion, losses or SAC: the ratio
of the two throughputs is the cost of everything around the convolutions; each time is the
fastest of --reps calls, update and bare interleaved. Frames are random;
the paper's networks (Appendix A.2) are used at any batch.
"""

from __future__ import annotations

import argparse
import itertools
import platform
import time

import numpy as np
import torch

from algorithms.common.replay import Replay
from algorithms.smuco import READINGS, SMuCoAgent, SMuCoConfig
from algorithms.smuco.model import ViewDecoder, ViewEncoder


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def timed(fn, device: torch.device, warmup: int, reps: int) -> float:
    """Seconds per call of fn, after `warmup` untimed calls."""
    for _ in range(warmup):
        fn()
    sync(device)
    start = time.perf_counter()
    for _ in range(reps):
        fn()
    sync(device)
    return (time.perf_counter() - start) / reps


def make_replay(render: int, stack: int, steps: int) -> Replay:
    replay = Replay(10 * steps, stack, steps, 1, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(2):
        replay.start_episode(rng.integers(0, 256, (1, 3, render, render), dtype=np.uint8))
        for t in range(steps):
            frame = rng.integers(0, 256, (1, 3, render, render), dtype=np.uint8)
            replay.add(rng.uniform(-1, 1, 1), 0.5, 1.0, frame, t == steps - 1)
    return replay


def update_step(cfg: SMuCoConfig, replay: Replay, device: torch.device):
    """One full SMuCo update of a fresh agent."""
    torch.manual_seed(0)
    agent = SMuCoAgent(cfg, (1, 3 * cfg.frame_stack, cfg.render_size, cfg.render_size), 1, device)
    return lambda: agent.update(replay, 1)


def images(cfg: SMuCoConfig) -> dict[str, int]:
    """Views an update encodes or decodes: with gradient (Eq. 8's encoded and decoded, the
    critic's when it trains the encoders) and forward only (the TD target's, and the
    critic's when it does not)."""
    b, t, v = cfg.batch_size, cfg.seq_len, cfg.num_views
    n = b * t if cfg.sac_transitions == "all" else b
    critic = max(cfg.critic_crops, 1) * n * v
    return {
        "encoded": b * (t + 1) * v + (critic if cfg.critic_trains_encoder else 0),
        "decoded": b * t * v,
        "forward": max(cfg.target_crops, 1) * n * v + (0 if cfg.critic_trains_encoder else critic),
    }


def bare_step(cfg: SMuCoConfig, device: torch.device):
    """One encoder and one decoder on the images of `images(cfg)`: forward and backward
    where the update takes a gradient, forward alone where it does not."""
    count = images(cfg)
    shape = (3 * cfg.frame_stack, cfg.view_size, cfg.view_size)
    enc = ViewEncoder(shape, cfg.latent_dim, cfg.encoder_fc_dim, cfg.num_filters, cfg.min_var)
    dec = ViewDecoder(shape, enc.sizes, cfg.latent_dim, cfg.num_filters)
    enc, dec = enc.to(device), dec.to(device)
    x = torch.rand(count["encoded"], *shape, device=device) * 255
    y = torch.rand(count["forward"], *shape, device=device) * 255

    def step() -> None:
        recon = dec(enc(x).mean[: count["decoded"]])
        recon.square().mean().backward()
        with torch.no_grad():
            enc(y)

    return step


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--views", default="1,2,5,10", help="values of V")
    p.add_argument("--seq-lens", default="1,5,10", help="values of T")
    p.add_argument("--batch", type=int, default=8, help="sequences per update")
    p.add_argument("--view-size", type=int, default=64, help="view side in pixels")
    p.add_argument(
        "--render-size", type=int, default=0, help="render side (0: view / 0.84, RAD's ratio)"
    )
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: default)")
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    p.add_argument("--reps", type=int, default=2, help="timed calls per setting")
    p.add_argument(
        "--readings", default="default", help=f"named readings, of {', '.join(READINGS)}"
    )
    args = p.parse_args()
    readings = args.readings.split(",")
    for name in readings:
        if name not in READINGS:
            p.error(f"--readings: unknown reading {name!r}; valid: {', '.join(READINGS)}")
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    name = args.device if args.device != "auto" else "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(name)
    hardware = (
        torch.cuda.get_device_name(device)
        if device.type == "cuda"
        else f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} threads"
    )
    render = args.render_size or round(args.view_size / 0.84)  # RAD's ratio, as the paper's
    seq_lens = [int(t) for t in args.seq_lens.split(",")]
    print(f"# SMuCo update, {hardware}, torch {torch.__version__}")
    print(f"# batch {args.batch}, {args.view_size}-px views rendered at {render}, paper networks")
    print(
        "| V | T | reading | views encoded (with gradient + forward only) | s/update "
        "| s (bare enc+dec) | update / bare throughput |"
    )
    print("|---|---|---|---|---|---|---|")
    replay = make_replay(render, 3, max(seq_lens) + 5)
    for v in (int(x) for x in args.views.split(",")):
        for t, name in itertools.product(seq_lens, readings):
            cfg = SMuCoConfig(
                **READINGS[name],
                reading=name,
                render_size=render,
                view_size=args.view_size,
                num_views=v,
                seq_len=t,
                batch_size=args.batch,
            )
            count = images(cfg)
            update, bare = update_step(cfg, replay, device), bare_step(cfg, device)
            per_update, per_bare = [], []
            for _ in range(args.reps):  # interleaved, so that both see the machine alike
                per_update.append(timed(update, device, 1, 1))
                per_bare.append(timed(bare, device, 1, 1))
            # The fastest of the interleaved calls: on a shared machine, the least disturbed.
            up, ba = min(per_update), min(per_bare)
            print(
                f"| {v} | {t} | {name} | {count['encoded']} + {count['forward']} | {up:.3f} "
                f"| {ba:.3f} | {ba / up:.2f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
