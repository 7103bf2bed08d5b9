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
`--save DIR` writes the representation of one configuration after its last step as a run
folder (config.json and checkpoint.pt, with SAC at its initial weights), which
`experiments/state_control.py --features DIR` trains SAC on, frozen.

python experiments/smuco_rep_probe.py --set render_size=56,view_size=48 --set use_rec=false \
    --steps 500,1000,2000,4000 [--save DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from agent_probe import (  # noqa: E402
    QUANTITIES,
    TASK,
    cross_validated,
    features,
    play,
    stacked,
    states_of,
)

from algorithms.common.replay import Replay  # noqa: E402
from algorithms.smuco.agent import PRESETS, SMuCoAgent, SMuCoConfig  # noqa: E402
from harness.config import field_types, parse_overrides, parse_value  # noqa: E402
from harness.errors import UserError  # noqa: E402
from harness.store import RunFolder  # noqa: E402

DEFAULT_BEHAVIOUR = Path("results/validation-cpu-300k/drq/dmc/cartpole-swingup/seed_2")


def configure(base: dict, text: str) -> SMuCoConfig:
    """The SMuCo config of `base` with the overrides 'k=v,k=v' of one --set, parsed as the
    harness parses them (the read-out is on the views the agent acts with)."""
    types = field_types(SMuCoConfig)
    sets = parse_overrides([item for item in text.split(",") if item])
    for key in sets:
        if key not in types:
            raise UserError(f"--set {key}: not a SMuCo config field; valid: {', '.join(types)}")
    values = base | {key: parse_value(key, value, types[key]) for key, value in sets.items()}
    return SMuCoConfig(**values)


def fill_replay(episodes, size: int, frame_stack: int, action_dim: int, seed: int) -> Replay:
    steps = max(len(ep["action"]) for ep in episodes)
    replay = Replay(10**7, frame_stack, steps, action_dim, seed)
    for ep in episodes:
        frames = ep["frames"][size]
        replay.start_episode(frames[0])
        for t, (a, r) in enumerate(zip(ep["action"], ep["reward"], strict=True)):
            replay.add(a, r, 1.0, frames[t + 1], t == len(ep["action"]) - 1)
    return replay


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
    p.add_argument("--save", type=Path, help="a new folder: the trained model as a run folder")
    args = p.parse_args()
    if args.save and len(args.set) > 1:
        p.error(f"--save keeps one configuration; got {len(args.set)} --set")
    if args.save and args.save.exists():
        p.error(f"--save {args.save}: already exists; name a new folder")
    torch.set_num_threads(args.threads)
    checkpoints = sorted(int(s) for s in args.steps.split(","))
    base = PRESETS["cpu"]
    if args.start_from:
        base = RunFolder(args.start_from).config()["agent"]
    try:
        cfgs = [configure(base, text) for text in args.set or [""]]
    except (UserError, ValueError) as err:
        p.error(str(err))
    t0 = time.time()
    episodes, action_dim = play(
        args.behaviour, {c.render_size for c in cfgs}, args.episodes, args.seed
    )
    states, ep_index = states_of(episodes)
    print(
        f"{len(states)} steps of {args.episodes} {TASK} episodes under {args.behaviour} "
        f"(return {np.mean([sum(ep['reward']) for ep in episodes]):.0f}), "
        f"{time.time() - t0:.0f} s; ridge R^2 of the posterior mean, held-out episodes"
    )
    print("| config | steps | s/step | " + " | ".join(QUANTITIES) + " |")
    print("|---|---:|---:|" + "---:|" * len(QUANTITIES))
    for text, cfg in zip(args.set or ["(cpu preset)"], cfgs, strict=True):
        replay = fill_replay(episodes, cfg.render_size, cfg.frame_stack, action_dim, args.seed)
        obs = stacked(episodes, cfg.render_size, cfg.frame_stack)
        torch.manual_seed(args.seed)
        agent = SMuCoAgent(cfg, obs.shape[1:], action_dim, torch.device("cpu"))
        if args.start_from:
            ckpt = RunFolder(args.start_from).load_checkpoint(map_location="cpu")
            agent.load_state_dict(ckpt["agent"])
        done, seconds = 0, 0.0
        for target in [0, *checkpoints]:
            start = time.perf_counter()
            while done < target:
                batch = replay.sample_sequences(cfg.batch_size, cfg.seq_len)
                views = agent.sequence_views(torch.as_tensor(batch["obs"]))
                agent.update_representation(views, torch.as_tensor(batch["action"]))
                done += 1
            seconds += time.perf_counter() - start
            x = features(agent, obs)
            (linear,) = cross_validated(x, states, ep_index, args.folds, 1.0, args.seed, mlp=False)
            cells = " | ".join(f"{v:.2f}" for v in linear.tolist())
            rate = f"{seconds / done:.3f}" if done else "–"
            print(f"| {text} | {done} | {rate} | {cells} |", flush=True)
        if args.save:
            save(args.save, agent, cfg, args)


def save(folder: Path, agent: SMuCoAgent, cfg: SMuCoConfig, args) -> None:
    """The probe's model as a run folder that agent_probe.load_agent reads."""
    behaviour = RunFolder(args.behaviour).config()
    folder.mkdir(parents=True)
    config = {
        "algo": "smuco",
        "task": TASK,
        "seed": args.seed,
        "agent": dataclasses.asdict(cfg),
        "train": {"action_repeat": behaviour["train"]["action_repeat"]},
        "made_by": "experiments/smuco_rep_probe.py, Eq. 8 only on the frames of "
        f"{args.episodes} episodes of {args.behaviour}; steps {args.steps}",
    }
    run = RunFolder(folder)
    run.write_config(config)
    run.save_checkpoint({"agent": agent.state_dict(), "counters": {"frame": 0}})
    print(f"saved the model of {config['made_by']} in {folder}")


if __name__ == "__main__":
    main()
