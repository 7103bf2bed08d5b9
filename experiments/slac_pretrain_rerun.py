"""Re-runs a SLAC run's model-only pretraining from its checkpoint taken before it, with
settings changed, to tell what keeps a model on the mean image.

A validation-study run evaluates (and checkpoints) at 20k frames, the end of the `cpu`
preset's 2500 seed steps, just before its pretraining phase: that checkpoint holds the
weights at initialisation and the replay of the seed steps. From it this script runs
`--updates` model-only updates (`SLACAgent.pretrain`, as the loop does), on the same replay
and its sampler's state, and prints the model's terms averaged over each `--every` updates:
the KL, the image's mean squared error per pixel and the reward's log-likelihood, beside the
error of the replay's mean image (what a decoder that draws the background alone reaches).

- `--set KEY=VALUE`: change an agent setting (a Python literal) before the weights are
  loaded; the run's own weights and optimiser states are kept where their shapes allow.
- `--init-seed S`: draw fresh weights under torch seed S instead of loading the run's (the
  same replay, other weights), to separate the weights from the data.

`--inspect` prints the end-of-run lines below for the run's checkpoint as it is (any frame),
without updating. `--replay-only` prints what the replay's first 20 episodes (the seed steps) show instead, from
any checkpoint of the run: their mean image's error, and the 5/25/50/75/95% quantiles of the
column where the frames differ from it (a proxy for the cart's position).

Each line also gives the largest single update's KL (a spike hides in a mean). At the end
it prints where the stuck state sits: the spread over windows of the posterior's z1 means
against z1's own standard deviation, the same for z2's samples, and the spread of the
decoder's image over windows against the images'; then, per module, the median size of
Adam's last step in units of its learning rate (a module frozen by an old gradient spike
takes steps far below it).

python experiments/slac_pretrain_rerun.py RUN_FOLDER [--updates 1500] [--every 250]
    [--set KEY=VALUE ...] [--init-seed S] [--replay-only | --inspect]
"""

from __future__ import annotations

import argparse
import ast
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from algorithms import ALGORITHMS  # noqa: E402
from algorithms.common.replay import Replay  # noqa: E402
from harness.loop import _set_rng_state  # noqa: E402
from harness.store import RunFolder  # noqa: E402
from tasks import make_env  # noqa: E402


def replay_stats(run: Path, episodes: int = 20) -> None:
    ckpt = RunFolder(run).load_checkpoint(map_location="cpu")
    eps = ckpt["replay"]["episodes"][:episodes]
    frames = np.concatenate([e["frames"].numpy() for e in eps]).astype(np.float32) / 255
    frames = frames.reshape(len(frames), -1, *frames.shape[-2:])  # (n, C, H, W)
    diff = frames - frames.mean(0, keepdims=True)
    weight = np.abs(diff).sum((1, 2))  # (n, W): how far each column is from the mean image
    column = (weight * np.arange(weight.shape[1])).sum(1) / weight.sum(1)
    q = np.quantile(column, [0.05, 0.25, 0.5, 0.75, 0.95])
    print(
        f"{run}: {len(eps)} episodes, {len(frames)} frames; mean image's error "
        f"{np.mean(diff**2):.5f}; difference's column (5-95%) {' '.join(f'{x:.1f}' for x in q)}"
    )


def load(run: Path, overrides: dict, init_seed: int | None, any_checkpoint: bool = False):
    folder = RunFolder(run)
    cfg = folder.config()
    entry = ALGORITHMS[cfg["algo"]]
    agent_cfg = entry.config(**{**cfg["agent"], **overrides})
    env = make_env(
        cfg["task"],
        seed=cfg["seed"],
        render_size=agent_cfg.render_size,
        frame_stack=agent_cfg.frame_stack,
        action_repeat=cfg["train"]["action_repeat"],
    )
    shape, action_dim = env.observation_space.shape, env.action_space.shape[0]
    steps = cfg["episode_frames"] // cfg["train"]["action_repeat"]
    ckpt = folder.load_checkpoint(map_location="cpu")
    before = (
        ckpt["counters"]["pretrain_done"] == 0 and ckpt["counters"]["step"] == agent_cfg.seed_steps
    )
    if not (any_checkpoint or before):
        raise SystemExit(f"{run}: its checkpoint is not the one before pretraining")
    torch.manual_seed(cfg["seed"] if init_seed is None else init_seed)
    agent = entry.agent(agent_cfg, shape, action_dim, torch.device("cpu"))
    if init_seed is None and not overrides:
        agent.load_state_dict(ckpt["agent"])
    elif init_seed is None:
        # The run's weights under changed settings: model and networks as stored.
        agent.nets.load_state_dict(ckpt["agent"]["nets"])
    replay = Replay(
        agent_cfg.replay_capacity, agent_cfg.frame_stack, steps, action_dim, cfg["seed"]
    )
    replay.load_state_dict(ckpt["replay"])
    _set_rng_state(ckpt["rng"])  # the run's RNGs as its pretraining found them
    return agent, replay


@torch.no_grad()
def where_it_sits(agent, replay, n: int = 64) -> dict[str, float]:
    """Measured on n windows drawn without moving the run's RNGs (the updates that follow
    are the run's own)."""
    replay_state, torch_state = replay.rng.bit_generator.state, torch.get_rng_state()
    w = agent.window(replay, n)
    replay.rng.bit_generator.state = replay_state
    model = agent.nets.model
    feats = model.compressor(w["images"])
    post = model.posterior(feats, w["action"])
    image = model.decoder(post.z)
    spread = lambda x: x.std(0).mean().item()  # noqa: E731  # over windows
    flat = w["images"].flatten(2)
    mean_image = flat.mean((0, 1), keepdim=True)
    torch.set_rng_state(torch_state)
    return {
        "z1 mean spread": spread(post.z1_mean),
        "z1 std": post.z1_std.mean().item(),
        "z2 spread": spread(post.z2),
        "decoder spread": spread(image.flatten(2)),
        "image spread": spread(flat),
        "mean-image mse": (flat - mean_image).pow(2).mean().item(),
    }


def adam_steps(agent) -> dict[str, float]:
    """Per module of the model, the median over its weights of Adam's last step in units of
    the learning rate, |m_hat| / (sqrt(v_hat) + eps): about 0.1-1 where a module learns, far
    below where an old gradient spike still fills its second moments (v decays by 0.999 an
    update)."""
    model, opt = agent.nets.model, agent.model_opt
    beta1, beta2 = opt.defaults["betas"]
    eps = opt.defaults["eps"]
    out = {}
    for name in ("compressor", "z1_posterior", "z1_prior", "decoder"):
        steps = []
        for p in getattr(model, name).parameters():
            st = opt.state.get(p)
            if not st:  # no update yet
                continue
            t = float(st["step"])
            m_hat = st["exp_avg"] / (1 - beta1**t)
            v_hat = st["exp_avg_sq"] / (1 - beta2**t)
            steps.append((m_hat.abs() / (v_hat.sqrt() + eps)).flatten())
        out[f"{name} step/lr"] = torch.cat(steps).median().item() if steps else float("nan")
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run", type=Path)
    p.add_argument("--updates", type=int, default=1500)
    p.add_argument("--every", type=int, default=250)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--init-seed", type=int, default=None)
    p.add_argument("--replay-only", action="store_true")
    p.add_argument("--inspect", action="store_true")
    args = p.parse_args()
    if args.replay_only:
        return replay_stats(args.run)
    torch.set_num_threads(1)
    if args.inspect:
        agent, replay = load(args.run, {}, None, any_checkpoint=True)
        counters = RunFolder(args.run).load_checkpoint(map_location="cpu")["counters"]
        print(f"{args.run}: checkpoint at frame {counters['frame']}")
        print(" ".join(f"{k} {v:.4g}" for k, v in where_it_sits(agent, replay).items()))
        print(" ".join(f"{k} {v:.3g}" for k, v in adam_steps(agent).items()))
        return None
    overrides = {}
    for pair in args.set:
        key, _, value = pair.partition("=")
        overrides[key] = ast.literal_eval(value)
    agent, replay = load(args.run, overrides, args.init_seed)
    print(f"{args.run} {overrides or ''} init-seed {args.init_seed}")
    print(" ".join(f"{k} {v:.4g}" for k, v in where_it_sits(agent, replay).items()))
    sums: dict[str, float] = {}
    kl_max = 0.0
    start = time.time()
    for i in range(args.updates):
        terms = agent.pretrain(replay, i)
        kl_max = max(kl_max, float(terms["kl"]))
        for key, value in terms.items():
            sums[key] = sums.get(key, 0.0) + float(value)
        if (i + 1) % args.every == 0:
            m = {k: v / args.every for k, v in sums.items()}
            sums = {}
            print(
                f"update {i + 1}: kl {m['kl']:.1f} (largest {kl_max:.3g}) "
                f"image_mse {m['image_mse']:.6f} reward_ll {m['reward_log_likelihood']:.2f} "
                f"({(time.time() - start) / (i + 1):.2f} s an update)",
                flush=True,
            )
            kl_max = 0.0
    print(" ".join(f"{k} {v:.4g}" for k, v in where_it_sits(agent, replay).items()))
    print(" ".join(f"{k} {v:.3g}" for k, v in adam_steps(agent).items()))


if __name__ == "__main__":
    main()
