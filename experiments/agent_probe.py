"""What a trained agent's representation says about cartpole's state: read-out probes.

For each run folder given, the agent is rebuilt from its `config.json` and the weights of
its last checkpoint. One behaviour policy (the stochastic policy of `--behaviour`, by
default the first run) plays cartpole-swingup episodes, and every observation is rendered
at each probed agent's render size, so all agents are probed on the same states. The
representation each agent's critic reads is recorded at every step: the critic head's 50-d
features for RAD and DrQ (RAD on the centre crop it acts on), the joint posterior's mean for
SMuCo (on the views it acts with: the centre windows, or its fixed windows with
view_windows=fixed). A ridge read-out
predicts the physical state (cart position, cosine and sine of the pole angle, cart
velocity, pole angular velocity), and so does a small MLP read-out (the critic reads the
features nonlinearly); each is scored by R^2 on held-out episodes, averaged over folds of
whole episodes, and says how much of each quantity the representation carries. The same agent at its initial weights is the floor:
what random features of these frames already carry.

python experiments/agent_probe.py RUN_DIR [RUN_DIR ...] [--behaviour RUN_DIR] [--episodes 20]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from algorithms import ALGORITHMS  # noqa: E402
from harness.store import RunFolder  # noqa: E402
from harness.store.identity import RETIRED_FIELDS  # noqa: E402
from tasks import make_env  # noqa: E402

TASK = "dmc/cartpole-swingup"
QUANTITIES = ("cart x", "cos angle", "sin angle", "cart vel", "angular vel")


def features(agent, obs: np.ndarray, chunk: int = 250) -> torch.Tensor:
    """The agent's `features`, the representation its critic reads, for observations
    (n, views, 3S, H, W), `chunk` at a time, in float64 for the read-outs."""
    return torch.cat(
        [agent.features(obs[i : i + chunk]) for i in range(0, len(obs), chunk)]
    ).double()


def load_agent(run: Path, shape: tuple[int, ...], action_dim: int, trained: bool):
    """The run's agent at its last checkpoint's weights, or at its initial weights, and the
    frames it had trained for."""
    folder = RunFolder(run)
    cfg = folder.config()
    entry = ALGORITHMS[cfg["algo"]]
    # Fields the code has retired (RETIRED_FIELDS) are left out: a SMuCo run stored with
    # act_views or sac_views is read on the views the agent acts with now (centre windows).
    fields = {k: v for k, v in cfg["agent"].items() if f"{cfg['algo']}.{k}" not in RETIRED_FIELDS}
    if cfg["algo"] == "rad":
        # RAD runs made before `encoder_tanh` existed squashed their features with tanh.
        fields.setdefault("encoder_tanh", True)
    torch.manual_seed(cfg["seed"])
    agent = entry.agent(entry.config(**fields), shape, action_dim, torch.device("cpu"))
    frames = 0
    if trained:
        ckpt = folder.load_checkpoint(map_location="cpu")
        agent.load_state_dict(ckpt["agent"])
        frames = ckpt["counters"]["frame"]
    return agent, frames


def play(behaviour: Path, sizes: set[int], episodes: int, seed: int):
    """Episodes of cartpole-swingup under the behaviour run's stochastic policy, every frame
    also rendered at each size in `sizes`. Returns one record per episode, with its single
    frames per size (steps + 1, each (1, 3, H, W)) and its actions, rewards and states
    (cart x, cos and sin of the angle, cart velocity, angular velocity) per step, and the
    action dimension."""
    cfg = RunFolder(behaviour).config()
    agent_cfg = cfg["agent"]
    env = make_env(
        cfg["task"],
        seed=seed,
        render_size=agent_cfg["render_size"],
        frame_stack=agent_cfg["frame_stack"],
        action_repeat=cfg["train"]["action_repeat"] or None,
    )
    shape, action_dim = env.observation_space.shape, env.action_space.shape[0]
    actor, _ = load_agent(behaviour, shape, action_dim, trained=True)
    physics = env.physics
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
    return out, action_dim


def stacked(episodes: list[dict], size: int, stack: int) -> np.ndarray:
    """The observation before every step, `stack` frames of `size` px, the first frame
    repeated at an episode's start as the environment stacks them: (steps, 1, 3S, H, W)."""
    obs = []
    for ep in episodes:
        frames = ep["frames"][size]
        for t in range(len(ep["action"])):
            past = [frames[max(t - k, 0)] for k in range(stack - 1, -1, -1)]
            obs.append(np.concatenate(past, axis=1))
    return np.stack(obs)


def states_of(episodes: list[dict]) -> tuple[torch.Tensor, np.ndarray]:
    """The states of every step (steps, 5) and the episode index of each."""
    states = torch.tensor([s for ep in episodes for s in ep["state"]], dtype=torch.float64)
    index = np.concatenate([np.full(len(ep["action"]), k) for k, ep in enumerate(episodes)])
    return states, index


def r2(pred: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    return 1.0 - (pred - y).pow(2).mean(0) / y.var(0)


def readouts(
    x: torch.Tensor, y: torch.Tensor, train: np.ndarray, ridge: float, seed: int, mlp: bool = True
):
    """Held-out R^2 per column of y for the read-outs of y from x, fitted on the rows
    `train`: ridge regression (with a bias) and, with `mlp`, an MLP (two hidden layers of
    64, Adam at 1e-3, 1,000 full-batch steps)."""
    test = ~train
    mu, sd = x[train].mean(0), x[train].std(0).clamp_min(1e-8)
    x = (x - mu) / sd
    y = (y - y[train].mean(0)) / y[train].std(0).clamp_min(1e-8)
    xb = torch.cat([x, torch.ones(len(x), 1, dtype=x.dtype)], dim=1)
    gram = xb[train].T @ xb[train] + ridge * torch.eye(xb.shape[1], dtype=x.dtype)
    w = torch.linalg.solve(gram, xb[train].T @ y[train])
    linear = r2(xb[test] @ w, y[test])
    if not mlp:
        return (linear,)
    torch.manual_seed(seed)
    net = torch.nn.Sequential(
        torch.nn.Linear(x.shape[1], 64),
        torch.nn.ReLU(),
        torch.nn.Linear(64, 64),
        torch.nn.ReLU(),
        torch.nn.Linear(64, y.shape[1]),
    ).double()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    for _ in range(1000):
        loss = (net(x[train]) - y[train]).pow(2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    with torch.no_grad():
        return linear, r2(net(x[test]), y[test])


def cross_validated(x, y, episode, folds: int, ridge: float, seed: int, mlp: bool = True):
    """Mean held-out R^2 of each read-out over `folds` folds of whole episodes."""
    scores = [readouts(x, y, episode % folds != f, ridge, seed, mlp) for f in range(folds)]
    return tuple(torch.stack(s).mean(0) for s in zip(*scores))


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("runs", nargs="+", type=Path, help="run folders with a checkpoint.pt")
    p.add_argument(
        "--behaviour", type=Path, help="the run whose policy plays (default: the first run)"
    )
    p.add_argument("--episodes", type=int, default=20, help="episodes played")
    p.add_argument("--folds", type=int, default=5, help="cross-validation folds of episodes")
    p.add_argument("--ridge", type=float, default=1.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    if not 2 <= args.folds <= args.episodes:
        p.error(f"--folds {args.folds}: needs 2 <= folds <= --episodes ({args.episodes})")
    torch.set_num_threads(args.threads)
    behaviour = args.behaviour or args.runs[0]
    configs = {run: RunFolder(run).config() for run in args.runs}
    tasks = {RunFolder(behaviour).config()["task"]}
    tasks |= {c["task"] for c in configs.values()}
    if tasks != {TASK}:
        p.error(f"runs of {', '.join(sorted(tasks))}: this probe reads the state of {TASK} only")
    sizes = {c["agent"]["render_size"] for c in configs.values()}
    episodes, action_dim = play(behaviour, sizes, args.episodes, args.seed)
    states, episode = states_of(episodes)
    ret = np.mean([sum(ep["reward"]) for ep in episodes])
    print(
        f"{len(episode)} steps of {args.episodes} episodes under {behaviour}'s policy "
        f"(return {ret:.0f}); held-out R^2 per quantity, mean over {args.folds} folds of episodes"
    )
    print("| run | frames | weights | read-out | " + " | ".join(QUANTITIES) + " |")
    print("|---|---:|---|---|" + "---:|" * len(QUANTITIES))
    for run, cfg in configs.items():
        obs = stacked(episodes, cfg["agent"]["render_size"], cfg["agent"]["frame_stack"])
        for trained in (True, False):
            agent, frames = load_agent(run, obs.shape[1:], action_dim, trained)
            x = features(agent, obs)
            weights = "trained" if trained else "initial"
            for name, score in zip(
                ("linear", "mlp"),
                cross_validated(x, states, episode, args.folds, args.ridge, args.seed),
            ):
                cells = " | ".join(f"{v:.2f}" for v in score.tolist())
                print(f"| {run} | {frames} | {weights} | {name} | {cells} |", flush=True)


if __name__ == "__main__":
    main()
