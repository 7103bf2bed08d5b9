"""Does SLAC's model learn cartpole from random play? The model-only pretraining phase alone,
measured on held-out episodes.

Uniform random actions on cartpole-swingup at SLAC's settings (64 px, one frame, action
repeat 4): `--episodes` episodes fill a replay, `--held-out` others are kept aside. The
agent (preset `--preset`) then runs `--updates` model-only updates (`SLACAgent.pretrain`,
what the training loop calls after the seed steps; a list measures after each). Before and
after, on the held-out episodes:

- the ELBO's terms per window of T + 1 frames (summed over time, averaged over windows, one
  fixed draw of the filter's noise): KL, image and reward log-likelihood, and the image's
  mean squared error per pixel;
- the same mean squared error for the training frames' mean image (what a decoder that
  draws the background alone reaches);
- a linear read-out (least squares on standardised features with an intercept, fitted on
  the training episodes) of the cart's position and the pole angle's cosine and sine from
  `features(obs)`, the filter's first step at its mean on a single frame, and from the
  filter's state z_T at its means after the frame's last T + 1 frames (what the critic reads,
  as a sample): R^2 per quantity on the held-out frames.

python experiments/slac_model_probe.py [--episodes 20] [--held-out 5] [--updates 2000[,N...]]
    [--set KEY=VALUE ...] [--picture PATH] [--checkpoint RUN [--play policy]] [--mlp] [--sampled]

`--checkpoint RUN`: measure a run's model as its last checkpoint holds it (its config.json's
agent settings and action repeat; no updates here), on random play of its seed, or with
`--play policy` on episodes its own policy plays (sampled, as in training: the pole up,
where the critic needs the velocity most). The read-outs include the pole's angular velocity, which a single frame
cannot give and the filter's z_T can; a third read-out is from the features of the frame
and the one before it, side by side.

`--mlp`: the z_T and two-frame read-outs again through a small MLP (`_fit_mlp_r2`), for what
a linear map cannot reach (a velocity from two angle estimates is a difference of
non-linear functions of the features).

`--sampled`: what the filter's noise leaves of z_T. The critic reads one sample of the filter
where the read-outs above read its means; this adds the share of z1_T's and z2_T's variance
that is noise (`filter_noise_share`) and, with `--mlp`, the MLP read-out from a sample.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from algorithms.common.replay import Replay  # noqa: E402
from algorithms.common.sac import mlp  # noqa: E402
from algorithms.slac.agent import SLACAgent  # noqa: E402
from harness.config import parse_overrides, resolve  # noqa: E402
from harness.store import RunFolder  # noqa: E402
from tasks import make_env  # noqa: E402

TASK = "dmc/cartpole-swingup"
QUANTITIES = ("cart x", "cos angle", "sin angle", "angular velocity")


def collect(episodes: int, seed: int, action_repeat: int, agent: SLACAgent | None = None):
    """Each episode's frames (n + 1, 1, 3, 64, 64), actions (n, 1), rewards (n,) and the
    states (n + 1, 4) of its frames. Uniform random actions, or `agent`'s own, sampled as in
    its training episodes."""
    env = make_env(TASK, seed=seed, render_size=64, frame_stack=1, action_repeat=action_repeat)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(episodes):
        obs, _ = env.reset()
        frames, actions, rewards, states = [obs], [], [], []
        action = None

        def state():
            qpos, qvel = env.physics.data.qpos, env.physics.data.qvel
            return [qpos[0], np.cos(qpos[1]), np.sin(qpos[1]), qvel[1]]

        states.append(state())
        done = False
        while not done:
            if agent is None:
                action = rng.uniform(-1.0, 1.0, 1).astype(np.float32)
            else:
                action = agent.act(obs, sample=True, first=action is None, prev_action=action)
            obs, reward, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
            frames.append(obs)
            actions.append(action)
            rewards.append(reward)
            states.append(state())
        out.append(
            (np.stack(frames), np.stack(actions), np.array(rewards, np.float32), np.array(states))
        )
    env.close()
    return out


def play_summary(episodes) -> str:
    """How the pole moves in the episodes: the mean |angular velocity|, the share of frames
    with the pole within about 25 degrees of upright (cos > 0.9), and the pole's full turns an
    episode (its unwrapped angle's net change over 2 pi): a policy that spins the pole and
    one that swings it up and holds it can score alike."""
    speed, upright, turns = [], [], []
    for *_, states in episodes:
        speed.append(np.abs(states[:, 3]).mean())
        upright.append((states[:, 1] > 0.9).mean())
        angle = np.unwrap(np.arctan2(states[:, 2], states[:, 1]))
        turns.append(abs(angle[-1] - angle[0]) / (2 * np.pi))
    return (
        f"the pole: |angular velocity| {np.mean(speed):.2f} rad/s, upright (cos > 0.9) "
        f"{np.mean(upright):.2f} of the frames, {np.mean(turns):.1f} full turns an episode"
    )


def windows(episodes, length: int, count: int, seed: int) -> dict[str, torch.Tensor]:
    """`count` fixed windows of length + 1 frames from the episodes."""
    rng = np.random.default_rng(seed)
    images, actions, rewards = [], [], []
    for e in rng.integers(len(episodes), size=count):
        frames, act, rew, _ = episodes[e]
        s = rng.integers(0, len(act) - length + 1)
        images.append(frames[s : s + length + 1, 0])
        actions.append(act[s : s + length])
        rewards.append(rew[s : s + length])
    return {
        "images": torch.as_tensor(np.stack(images)).float() / 255.0,
        "action": torch.as_tensor(np.stack(actions)),
        "reward": torch.as_tensor(np.stack(rewards)),
    }


@torch.no_grad()
def elbo_terms(agent: SLACAgent, w: dict[str, torch.Tensor]) -> dict[str, float]:
    torch.manual_seed(0)  # the same filter noise before and after
    _, terms = agent.nets.model.loss(w["images"], w["action"], w["reward"])
    return {k: v.item() for k, v in terms.items()}


@torch.no_grad()
def reconstructions(agent: SLACAgent, w: dict[str, torch.Tensor], count: int = 4) -> np.ndarray:
    """The first `count` held-out windows' first four frames above the decoder's means at
    the filter's means: (2 * count * 64, 4 * 64, 3) uint8."""
    model = agent.nets.model
    images = w["images"][:count]
    post = model.posterior(model.compressor(images), w["action"][:count], sample=False)
    out = model.decoder(post.z).clamp(0.0, 1.0)
    rows = []
    for target, drawn in zip(images[:, :4], out[:, :4]):
        rows += [torch.cat(list(target), 2), torch.cat(list(drawn), 2)]
    return (torch.cat(rows, 1).permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)


def readout_r2(agent: SLACAgent, train, held_out) -> np.ndarray:
    def design(episodes):
        frames = np.concatenate([ep[0] for ep in episodes])
        feats = torch.cat([agent.features(frames[i : i + 500]) for i in range(0, len(frames), 500)])
        x = np.concatenate([feats.numpy(), np.ones((len(frames), 1))], axis=1)
        return x, np.concatenate([ep[3] for ep in episodes])

    return _fit_r2(design(train), design(held_out))


def _fit_r2(train: tuple[np.ndarray, np.ndarray], held_out: tuple[np.ndarray, np.ndarray]):
    """Least squares from features (with a last column of ones) to states, fitted on `train`;
    R^2 per quantity on `held_out`. The features are standardised by the training rows' mean
    and std first: a penalty or a scale on raw features would favour the large, constant
    ones."""
    x, y = train
    mean, std = x[:, :-1].mean(0), x[:, :-1].std(0) + 1e-8

    def standard(x: np.ndarray) -> np.ndarray:
        return np.concatenate([(x[:, :-1] - mean) / std, x[:, -1:]], axis=1)

    coef = np.linalg.lstsq(standard(x), y, rcond=None)[0]
    x, y = held_out
    residual = ((y - standard(x) @ coef) ** 2).sum(0)
    return 1.0 - residual / ((y - y.mean(0)) ** 2).sum(0)


def _fit_mlp_r2(
    train: tuple[np.ndarray, np.ndarray], held_out: tuple[np.ndarray, np.ndarray], seed: int = 0
) -> np.ndarray:
    """R^2 per quantity on `held_out` of a non-linear read-out: two ReLU layers of 256 on
    standardised features to standardised states (Adam 1e-3, minibatches of 256). The last
    fifth of the training rows (its last episodes) picks the epoch; the held-out episodes
    only score it."""
    x, y = train
    x = x[:, :-1]
    mean, std = x.mean(0), x.std(0) + 1e-8
    y_mean, y_std = y.mean(0), y.std(0) + 1e-8

    def tensors(x: np.ndarray, y: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        return (
            torch.as_tensor((x - mean) / std, dtype=torch.float32),
            torch.as_tensor((y - y_mean) / y_std, dtype=torch.float32),
        )

    cut = int(0.8 * len(x))
    fit_x, fit_y = tensors(x[:cut], y[:cut])
    val_x, val_y = tensors(x[cut:], y[cut:])
    test_x, test_y = tensors(held_out[0][:, :-1], held_out[1])
    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    net = mlp(x.shape[1], 256, y.shape[1])
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    best, best_state = float("inf"), None
    for _ in range(200):
        for idx in torch.randperm(len(fit_x), generator=generator).split(256):
            loss = ((net(fit_x[idx]) - fit_y[idx]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            val = ((net(val_x) - val_y) ** 2).mean().item()
        if val < best:
            best, best_state = val, {k: v.clone() for k, v in net.state_dict().items()}
    net.load_state_dict(best_state)
    with torch.no_grad():
        residual = ((net(test_x) - test_y) ** 2).sum(0).numpy()
    return 1.0 - residual / ((test_y - test_y.mean(0)) ** 2).sum(0).numpy()


def filter_states(agent: SLACAgent, episodes, sample: bool = False) -> list[np.ndarray]:
    """The filter's state z_T = (z1_T, z2_T) run over each frame's last T + 1 frames and the
    T actions between them, for every frame with T before it in its episode: at its means,
    or as the critic reads it, one sample of the filter (torch's global generator)."""
    t_len = agent.cfg.sequence_length
    model = agent.nets.model
    states = []
    for frames, actions, _, _ in episodes:
        with torch.no_grad():
            f = model.compressor(torch.as_tensor(frames[:, 0]).float() / 255.0)
            a = torch.as_tensor(actions)
            idx = torch.arange(t_len + 1) + torch.arange(len(frames) - t_len)[:, None]
            states.append(model.posterior(f[idx], a[idx[:, :-1]], sample=sample).z[:, -1].numpy())
    return states


def filter_readout_r2(
    agent: SLACAgent, train, held_out, fit=_fit_r2, sample: bool = False, seed: int = 0
) -> np.ndarray:
    """R^2 of the same read-out from the filter's state z_T (`filter_states`): at its means,
    or (`sample`) from one draw of the filter per frame, what the critic reads."""
    t_len = agent.cfg.sequence_length

    def design(episodes):
        x = np.concatenate(filter_states(agent, episodes, sample))
        y = np.concatenate([ep[3][t_len:] for ep in episodes])
        return np.concatenate([x, np.ones((len(x), 1))], axis=1), y

    # Its own draws: the pretraining after a measurement goes on as without `--sampled`.
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        return fit(design(train), design(held_out))


def filter_noise_share(agent: SLACAgent, episodes, seed: int = 0) -> tuple[float, float]:
    """How much of what the critic reads is the filter's noise: for z1_T and z2_T apart, the
    noise's variance (half the squared difference of two independent draws, summed over the
    dimensions) over the samples' total variance across frames. 0: the samples are the
    means; 1: nothing but noise."""
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        one = np.concatenate(filter_states(agent, episodes, sample=True))
        two = np.concatenate(filter_states(agent, episodes, sample=True))
    z1 = agent.cfg.z1_dim
    shares = []
    for part in (slice(0, z1), slice(z1, None)):
        noise = 0.5 * ((one[:, part] - two[:, part]) ** 2).mean(0).sum()
        shares.append(float(noise / one[:, part].var(0).sum()))
    return shares[0], shares[1]


def pair_readout_r2(agent: SLACAgent, train, held_out, fit=_fit_r2) -> np.ndarray:
    """R^2 of the same read-out from the compressor's features of a frame and the one
    before it, concatenated (part of what the actor reads), on the filter read-out's rows."""
    t_len = agent.cfg.sequence_length
    compressor = agent.nets.model.compressor

    def design(episodes):
        feats, states = [], []
        for frames, _, _, state in episodes:
            with torch.no_grad():
                f = compressor(torch.as_tensor(frames[:, 0]).float() / 255.0).numpy()
            feats.append(np.concatenate([f[t_len - 1 : -1], f[t_len:]], axis=1))
            states.append(state[t_len:])
        x = np.concatenate(feats)
        return np.concatenate([x, np.ones((len(x), 1))], axis=1), np.concatenate(states)

    return fit(design(train), design(held_out))


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--held-out", type=int, default=5)
    p.add_argument(
        "--updates",
        default=None,
        help="N or N1,N2,...: measure after each (default: the preset's pretrain_updates)",
    )
    p.add_argument("--preset", default="cpu")
    p.add_argument("--checkpoint", default=None, help="a run folder: measure its checkpoint")
    p.add_argument("--windows", type=int, default=64, help="held-out windows for the ELBO terms")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument(
        "--mlp",
        action="store_true",
        help="also read the states out of z_T and two frames' features with a small MLP",
    )
    p.add_argument(
        "--play",
        choices=("random", "policy"),
        default="random",
        help="who acts in the probe's episodes: uniform random actions, or (with --checkpoint) "
        "the checkpoint's own policy, sampled",
    )
    p.add_argument(
        "--sampled",
        action="store_true",
        help="also the share of z_T's variance that is the filter's noise, and (with --mlp) "
        "the MLP read-out from one sample of z_T, as the critic reads it",
    )
    p.add_argument(
        "--picture",
        default=None,
        help="a PNG path: held-out frames above their reconstructions, a column per milestone",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a config override on top of the preset, as `harness run --set` (repeatable)",
    )
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    overrides = parse_overrides(args.set)
    run_cfg = resolve("slac", TASK, args.seed, args.preset, overrides=overrides)
    cfg, action_repeat = run_cfg.agent, run_cfg.action_repeat
    if args.checkpoint:
        folder = RunFolder(args.checkpoint)
        saved = folder.config()
        cfg = type(cfg)(**saved["agent"])
        action_repeat = saved["train"]["action_repeat"]  # the run's, not the preset's
    text = str(cfg.pretrain_updates) if args.updates is None else args.updates
    milestones = sorted(int(n) for n in text.split(","))

    actor = None
    if args.play == "policy":
        if not args.checkpoint:
            raise SystemExit("--play policy: needs --checkpoint RUN, whose agent plays")
        torch.manual_seed(args.seed)
        actor = SLACAgent(cfg, (1, 3, 64, 64), 1, torch.device("cpu"))
        actor.load_state_dict(folder.load_checkpoint(map_location="cpu")["agent"])
    began = time.perf_counter()
    train = collect(args.episodes, args.seed, action_repeat, actor)
    held_out = collect(args.held_out, args.seed + 10_000, action_repeat, actor)
    returns = [float(ep[2].sum()) for ep in train + held_out]
    print(f"{args.play} play: return {np.mean(returns):.0f} +- {np.std(returns):.0f} an episode")
    print(play_summary(train + held_out))
    steps = len(train[0][1])
    replay = Replay(cfg.replay_capacity, 1, steps, 1, seed=args.seed)
    for frames, actions, rewards, _ in train:
        replay.start_episode(frames[0])
        for t in range(len(actions)):
            replay.add(actions[t], float(rewards[t]), 1.0, frames[t + 1], t == len(actions) - 1)
    print(f"collected {args.episodes} + {args.held_out} episodes of {steps} steps "
          f"in {time.perf_counter() - began:.0f} s")  # fmt: skip
    # The floor a decoder reaches by drawing the background alone: the training frames' mean.
    mean_image = np.concatenate([ep[0] for ep in train])[:, 0].mean(0) / 255.0
    w_frames = windows(held_out, cfg.sequence_length, args.windows, args.seed)["images"]
    floor = ((w_frames - torch.as_tensor(mean_image).float()) ** 2).mean().item()
    print(f"image_mse of the training frames' mean image on the held-out windows: {floor:.4g}")

    torch.manual_seed(args.seed)
    agent = SLACAgent(cfg, (1, 3, 64, 64), 1, torch.device("cpu"))
    if args.checkpoint:
        agent.load_state_dict(folder.load_checkpoint(map_location="cpu")["agent"])
        milestones = []
    w = windows(held_out, cfg.sequence_length, args.windows, args.seed)

    pictures = []

    def measure(n: int):
        if args.picture:
            pictures.append(reconstructions(agent, w))
        return (
            n,
            elbo_terms(agent, w),
            readout_r2(agent, train, held_out),
            filter_readout_r2(agent, train, held_out),
            pair_readout_r2(agent, train, held_out),
            filter_readout_r2(agent, train, held_out, _fit_mlp_r2) if args.mlp else None,
            pair_readout_r2(agent, train, held_out, _fit_mlp_r2) if args.mlp else None,
            filter_readout_r2(agent, train, held_out, _fit_mlp_r2, True, args.seed)
            if args.mlp and args.sampled
            else None,
            filter_noise_share(agent, held_out, args.seed) if args.sampled else None,
        )

    points = [measure(0)]
    began, done = time.perf_counter(), 0
    for target in milestones:
        for i in range(done, target):
            agent.pretrain(replay, i)
        done = target
        points.append(measure(done))
    seconds = time.perf_counter() - began
    if args.picture:
        from PIL import Image

        gap = np.full((pictures[0].shape[0], 8, 3), 255, np.uint8)
        columns = [x for picture in pictures for x in (picture, gap)][:-1]
        Image.fromarray(np.concatenate(columns, 1)).save(args.picture)

    source = f"{args.checkpoint}'s checkpoint" if args.checkpoint else f"{args.preset} preset"
    per_update = cfg.pretrain_batch_size or cfg.model_batch_size
    print(f"{done} model-only updates ({source}, batch {per_update}, "
          f"model_lr {cfg.model_lr:g}, decoder_std {cfg.decoder_std:.4g}, "
          f"{args.threads} thread) in {seconds:.0f} s\n")  # fmt: skip
    print("| held out, after N updates | " + " | ".join(str(p[0]) for p in points) + " |")
    print("|---|" + "---:|" * len(points))
    for key in ("kl", "image_log_likelihood", "reward_log_likelihood", "image_mse"):
        print(f"| {key} | " + " | ".join(f"{p[1][key]:.4g}" for p in points) + " |")
    elbo = [
        p[1]["image_log_likelihood"] + p[1]["reward_log_likelihood"] - p[1]["kl"] for p in points
    ]
    print("| ELBO | " + " | ".join(f"{e:.4g}" for e in elbo) + " |")
    for k, name in enumerate(QUANTITIES):
        print(
            f"| R^2 {name}, features(obs) | " + " | ".join(f"{p[2][k]:.3f}" for p in points) + " |"
        )
    for k, name in enumerate(QUANTITIES):
        print(
            f"| R^2 {name}, filter's z_T | " + " | ".join(f"{p[3][k]:.3f}" for p in points) + " |"
        )
    for k, name in enumerate(QUANTITIES):
        cells = " | ".join(f"{p[4][k]:.3f}" for p in points)
        print(f"| R^2 {name}, two frames' features | {cells} |")
    if args.mlp:
        for column, source in ((5, "filter's z_T"), (6, "two frames' features")):
            for k, name in enumerate(QUANTITIES):
                cells = " | ".join(f"{p[column][k]:.3f}" for p in points)
                print(f"| R^2 {name}, {source}, MLP | {cells} |")
    if args.sampled:
        if args.mlp:
            for k, name in enumerate(QUANTITIES):
                cells = " | ".join(f"{p[7][k]:.3f}" for p in points)
                print(f"| R^2 {name}, a sample of z_T, MLP | {cells} |")
        for k, part in enumerate(("z1_T", "z2_T")):
            cells = " | ".join(f"{p[8][k]:.3f}" for p in points)
            print(f"| noise's share of {part}'s variance | {cells} |")


if __name__ == "__main__":
    main()
