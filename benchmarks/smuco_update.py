"""SMuCo update time and images per second as the views V and the sequence length T grow,
against the bare forward-backward of one view encoder plus decoder in the same run.

python benchmarks/smuco_update.py [--views 1,2,5,10] [--seq-lens 1,5,10] [--batch 8]
                                  [--view-size 64] [--threads 1] [--device auto]
                                  [--sac-views act,train] [--critic-trains-encoder false,true]

One SMuCo update encodes B (T+1) V views and decodes B T V of them (Algorithm 1, lines
12-15: the representation step, then critic, actor and temperature); with `sac_views=act`
(the default) it also encodes the B (T+1) V acting views SAC reads, forward only, and with
`critic_trains_encoder=true` (the `cpu` preset's) it encodes SAC's B T V views once more, with
gradient, for the critic's step. The bare
baseline pushes the same numbers of images through one ViewEncoder and one ViewDecoder,
forward and backward, with no optimizer, views, fusion, losses or SAC: the ratio of the two
throughputs is the cost of everything around the convolutions. Frames are random; the paper's networks
(Appendix A.2) are used at any batch.
"""

from __future__ import annotations

import argparse
import itertools
import platform
import time

import numpy as np
import torch

from algorithms.common.replay import Replay
from algorithms.smuco import SMuCoAgent, SMuCoConfig
from algorithms.smuco.model import ViewDecoder, ViewEncoder
from harness.config import parse_value
from harness.errors import UserError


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


def bare_step(cfg: SMuCoConfig, encoded: int, decoded: int, device: torch.device):
    """One encoder on `encoded` views and one decoder on `decoded` of their means, forward
    and backward."""
    shape = (3 * cfg.frame_stack, cfg.view_size, cfg.view_size)
    enc = ViewEncoder(shape, cfg.latent_dim, cfg.encoder_fc_dim, cfg.num_filters, cfg.min_var)
    dec = ViewDecoder(shape, enc.sizes, cfg.latent_dim, cfg.num_filters)
    enc, dec = enc.to(device), dec.to(device)
    x = torch.rand(encoded, *shape, device=device) * 255

    def step() -> None:
        recon = dec(enc(x).mean[:decoded])
        recon.square().mean().backward()

    return step


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--views", default="1,2,5,10", help="values of V")
    p.add_argument("--seq-lens", default="1,5,10", help="values of T")
    p.add_argument("--batch", type=int, default=8, help="sequences per update")
    p.add_argument("--view-size", type=int, default=64, help="view side in pixels")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: default)")
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    p.add_argument("--reps", type=int, default=2, help="timed calls per setting")
    p.add_argument("--sac-views", default="act", help="values of sac_views, e.g. act,train")
    p.add_argument(
        "--critic-trains-encoder",
        default="false",
        help="values of critic_trains_encoder, e.g. false,true",
    )
    args = p.parse_args()
    try:  # booleans as the harness's --set reads them
        cte_values = [
            parse_value("critic_trains_encoder", text, bool)
            for text in args.critic_trains_encoder.split(",")
        ]
    except UserError as e:
        p.error(f"--critic-trains-encoder: {e}")
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    name = args.device if args.device != "auto" else "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(name)
    hardware = (
        torch.cuda.get_device_name(device)
        if device.type == "cuda"
        else f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} threads"
    )
    render = round(args.view_size / 0.84)  # RAD's crop ratio, as the paper preset
    seq_lens = [int(t) for t in args.seq_lens.split(",")]
    print(f"# SMuCo update, {hardware}, torch {torch.__version__}")
    print(f"# batch {args.batch}, {args.view_size}-px views rendered at {render}, paper networks")
    print(
        "| V | T | SAC views | critic trains encoders | views encoded | s/update "
        "| views/s (update) | views/s (bare enc+dec) | update / bare |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    replay = make_replay(render, 3, max(seq_lens) + 5)
    for v in (int(x) for x in args.views.split(",")):
        settings = itertools.product(seq_lens, args.sac_views.split(","), cte_values)
        for t, sac_views, cte in settings:
            cfg = SMuCoConfig(
                render_size=render,
                view_size=args.view_size,
                num_views=v,
                seq_len=t,
                batch_size=args.batch,
                sac_views=sac_views,
                critic_trains_encoder=cte,
            )
            images = args.batch * (t + 1) * v  # through Eq. 8's encoders, with gradient
            per_update = timed(update_step(cfg, replay, device), device, 1, args.reps)
            bare = bare_step(cfg, images, args.batch * t * v, device)
            per_bare = timed(bare, device, 1, args.reps)
            print(
                f"| {v} | {t} | {sac_views} | {'yes' if cte else 'no'} | {images} | {per_update:.3f} | "
                f"{images / per_update:.0f} | {images / per_bare:.0f} | "
                f"{per_bare / per_update:.2f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
