"""Cheap checks of SMuCo's readings on one saved replay, before any long run (issue 20).

Episodes of cartpole-swingup are played once (uniform random actions, or the stochastic
policy of a run folder with a checkpoint) at the `cpu` preset's render size and saved to
`--replay FILE` (loaded when it exists), so every reading is measured on the same frames.
The last `--held-out` episodes are kept out of the replay. For each reading a fresh agent
(the `cpu` preset with that reading, and any `--set`) trains offline on the replay with its
own `update` for `--updates` updates, and every `--every` updates the script reports:

- drift: ||z_k - z_{k-1}|| / std(z_k), the mean over held-out observations of how far the
  representation SAC reads (the posterior mean on the acting views) moved since the last
  report, in units of its spread over those observations; for the target encoders too when
  the reading has them (the z the TD target reads);
- TD: the critic's TD loss of the last update;
- Q against Monte-Carlo: on the held-out steps, the mean of min(Q1, Q2)(z_t, a_t) of the
  actions taken, the mean discounted return that followed them (gamma of the config, cut at
  the episode's end), and their correlation. Q estimates the soft value of the learned
  policy, the return is the behaviour's: the gap says how far Q has drifted from what the
  data shows, the correlation whether Q orders the states at all. The return is cut at the
  episode's end and z holds no clock, so the script first prints how much the step index
  alone orders the return (and the step's reward): a bound on what the correlation can show;
- offsets: R^2 of a ridge read-out, cross-validated over folds of held-out episodes, of the
  V crop offsets (top and left of each view's window) from the joint posterior's mean on V
  random crops: how much of z is crop position rather than state.

python experiments/smuco_diagnostics.py --readings default,drq --updates 1500 --every 300 \
    [--episodes 12] [--held-out 3] [--behaviour random|RUN_DIR] [--replay FILE] [--set k=v]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from agent_probe import load_agent  # noqa: E402

from algorithms.common.replay import Replay  # noqa: E402
from algorithms.smuco import SMuCoAgent  # noqa: E402
from harness.config import parse_overrides, resolve  # noqa: E402
from harness.errors import UserError  # noqa: E402
from tasks import make_env  # noqa: E402

TASK = "dmc/cartpole-swingup"


def play(behaviour: str, episodes: int, render: int, stack: int, seed: int) -> dict:
    """Episodes as arrays: frames (E, L+1, cams, 3, H, W) uint8, actions (E, L, A), rewards
    (E, L). `behaviour` is 'random' or a run folder whose stochastic policy acts."""
    env = make_env(TASK, seed=seed, render_size=render, frame_stack=stack)
    action_dim = env.action_space.shape[0]
    rng = np.random.default_rng(seed)
    actor = None
    if behaviour != "random":
        actor, _ = load_agent(Path(behaviour), env.observation_space.shape, action_dim, True)
    frames, actions, rewards = [], [], []
    for _ in range(episodes):
        obs, _ = env.reset()
        ep_frames, ep_actions, ep_rewards = [obs[:, -3:]], [], []
        done = False
        while not done:
            if actor is None:
                action = rng.uniform(-1.0, 1.0, action_dim).astype(np.float32)
            else:
                action = actor.act(obs, sample=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            ep_frames.append(obs[:, -3:])
            ep_actions.append(action)
            ep_rewards.append(reward)
            done = terminated or truncated
        frames.append(np.stack(ep_frames))
        actions.append(np.stack(ep_actions))
        rewards.append(np.asarray(ep_rewards, dtype=np.float32))
    return {"frames": np.stack(frames), "action": np.stack(actions), "reward": np.stack(rewards)}


def to_replay(data: dict, episodes: range, stack: int, seed: int) -> Replay:
    steps, action_dim = data["action"].shape[1:]
    replay = Replay(len(episodes) * steps, stack, steps, action_dim, seed)
    for e in episodes:
        replay.start_episode(data["frames"][e, 0])
        for t in range(steps):
            last = t == steps - 1
            replay.add(
                data["action"][e, t], data["reward"][e, t], 1.0, data["frames"][e, t + 1], last
            )
    return replay


def stacked(frames: np.ndarray, stack: int) -> np.ndarray:
    """Observations before every step of one episode's frames (L+1, cams, 3, H, W): the
    last `stack` frames, the first repeated at the start, (L, cams, 3 stack, H, W)."""
    padded = np.concatenate([np.repeat(frames[:1], stack - 1, 0), frames])
    steps = frames.shape[0] - 1
    out = np.stack([padded[t : t + stack] for t in range(steps)])  # (L, stack, cams, 3, H, W)
    return out.transpose(0, 2, 1, 3, 4, 5).reshape(steps, frames.shape[1], -1, *frames.shape[-2:])


def returns(rewards: np.ndarray, gamma: float) -> np.ndarray:
    out, running = np.empty_like(rewards), 0.0
    for t in range(len(rewards) - 1, -1, -1):
        running = rewards[t] + gamma * running
        out[t] = running
    return out


def drift(now: torch.Tensor, before: torch.Tensor | None) -> float:
    if before is None:
        return float("nan")
    spread = (now - now.mean(0)).pow(2).sum(1).mean().sqrt()
    return float((now - before).norm(dim=1).mean() / spread)


def ridge_r2(x: np.ndarray, y: np.ndarray, groups: np.ndarray, ridge: float = 1.0) -> float:
    """Mean R^2 over targets of a ridge read-out, each fold one group held out."""
    scores = []
    for g in np.unique(groups):
        train, test = groups != g, groups == g
        mu, sd = x[train].mean(0), x[train].std(0) + 1e-8
        a = np.c_[(x[train] - mu) / sd, np.ones(train.sum())]
        w = np.linalg.solve(a.T @ a + ridge * np.eye(a.shape[1]), a.T @ y[train])
        pred = np.c_[(x[test] - mu) / sd, np.ones(test.sum())] @ w
        resid = ((y[test] - pred) ** 2).sum(0)
        total = ((y[test] - y[test].mean(0)) ** 2).sum(0) + 1e-12
        scores.append(1.0 - resid / total)
    return float(np.mean(scores))


def offsets_r2(agent: SMuCoAgent, obs: np.ndarray, groups: np.ndarray, seed: int) -> float:
    """R^2 of the V crop offsets from the joint posterior's mean on V random crops."""
    cfg = agent.cfg
    gen = np.random.default_rng(seed)
    room = cfg.render_size - cfg.view_size
    n, s = len(obs), cfg.view_size
    offsets = gen.integers(0, room + 1, (n, cfg.num_views, 2))
    x = torch.as_tensor(obs)
    cams = np.arange(cfg.num_views) % obs.shape[1]
    views = torch.stack(
        [
            torch.stack(
                [
                    x[i, cams[v], :, oy : oy + s, ox : ox + s]
                    for v, (oy, ox) in enumerate(offsets[i])
                ]
            )
            for i in range(n)
        ]
    ).float()
    with torch.no_grad():
        z = agent.model.posterior(views).mean.double().numpy()
    return ridge_r2(z, offsets.reshape(n, -1).astype(np.float64), groups)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--readings", default="default,drq", help="named readings, comma separated")
    p.add_argument("--set", action="append", default=[], help="KEY=VALUE for every reading")
    p.add_argument("--updates", type=int, default=1500)
    p.add_argument("--every", type=int, default=300)
    p.add_argument("--episodes", type=int, default=12, help="episodes played, held-out included")
    p.add_argument("--held-out", type=int, default=3)
    p.add_argument("--behaviour", default="random", help="'random' or a run folder")
    p.add_argument("--replay", type=Path, help="an .npz of the episodes: loaded, else saved")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    if not 2 <= args.held_out < args.episodes:
        # the offsets' read-out holds one held-out episode out at a time: it needs two
        p.error(f"--held-out {args.held_out}: needs 2 <= held-out < --episodes ({args.episodes})")
    torch.set_num_threads(args.threads)
    try:
        sets = parse_overrides(args.set)
        cfgs = {
            name: resolve("smuco", TASK, args.seed, "cpu", overrides=sets | {"reading": name}).agent
            for name in args.readings.split(",")
        }
    except UserError as err:
        p.error(str(err))
    sizes = {(c.render_size, c.frame_stack) for c in cfgs.values()}
    if len(sizes) > 1:
        p.error(f"the readings render at different sizes {sorted(sizes)}; one replay needs one")
    ((render, stack),) = sizes
    t0 = time.time()
    if args.replay and args.replay.exists():
        data = dict(np.load(args.replay))
        source = f"loaded {args.replay}"
    else:
        data = play(args.behaviour, args.episodes, render, stack, args.seed)
        source = f"played under {args.behaviour}"
        if args.replay:
            np.savez_compressed(args.replay, **data)
            source += f", saved to {args.replay}"
    n_eps = data["action"].shape[0]
    train_eps, test_eps = range(n_eps - args.held_out), range(n_eps - args.held_out, n_eps)
    print(
        f"{n_eps} episodes of {TASK} ({source}, {time.time() - t0:.0f} s), return "
        f"{data['reward'].sum(1).mean():.0f}; {len(test_eps)} held out; {render}-px frames"
    )
    # The Monte-Carlo return is cut at the episode's end, and z holds no clock: how much of
    # it the step index alone orders bounds what corr(Q, MC) can show.
    gamma = next(iter(cfgs.values())).discount
    mc = np.concatenate([returns(data["reward"][e], gamma) for e in test_eps])
    step = np.concatenate([np.arange(data["action"].shape[1]) for _ in test_eps])
    reward = np.concatenate([data["reward"][e] for e in test_eps])
    print(
        f"held-out MC return: corr with the step index {np.corrcoef(mc, step)[0, 1]:.2f}, "
        f"with the step's reward {np.corrcoef(mc, reward)[0, 1]:.2f}"
    )
    print(
        "| reading | updates | s/update | drift z | drift target z | TD loss | Q (held out) "
        "| MC return | corr(Q, MC) | offsets R^2 |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, cfg in cfgs.items():
        obs = np.concatenate([stacked(data["frames"][e], stack) for e in test_eps])
        act = torch.as_tensor(np.concatenate([data["action"][e] for e in test_eps]))
        mc = np.concatenate([returns(data["reward"][e], cfg.discount) for e in test_eps])
        groups = np.concatenate([np.full(data["action"].shape[1], e) for e in test_eps])
        replay = to_replay(data, train_eps, stack, args.seed)
        torch.manual_seed(args.seed)
        agent = SMuCoAgent(cfg, obs.shape[1:], act.shape[1], torch.device("cpu"))
        before = {"online": None, "target": None}
        done, seconds, td = 0, 0.0, float("nan")
        for target in range(0, args.updates + 1, args.every):
            start = time.perf_counter()
            while done < target:
                td = float(agent.update(replay, done)["critic_loss"])
                done += 1
            seconds += time.perf_counter() - start
            x = torch.as_tensor(obs)
            with torch.no_grad():
                z = agent.features(obs)
                cells = {"online": drift(z, before["online"]), "target": float("nan")}
                before["online"] = z
                if agent.target_encoders is not None:
                    zt = agent.model.posterior(agent.acting_views(x), agent.target_encoders).mean
                    cells["target"] = drift(zt, before["target"])
                    before["target"] = zt
                q = torch.min(*agent.critic(z, act)).squeeze(1).double().numpy()
            corr = float(np.corrcoef(q, mc)[0, 1]) if q.std() > 0 else float("nan")
            r2 = offsets_r2(agent, obs, groups, args.seed)
            rate = f"{seconds / done:.3f}" if done else "–"
            print(
                f"| {name} | {done} | {rate} | {cells['online']:.3f} | {cells['target']:.3f} "
                f"| {td:.3f} | {q.mean():.1f} | {mc.mean():.1f} | {corr:.2f} | {r2:.2f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
