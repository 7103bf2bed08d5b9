"""The one training loop every algorithm runs in.

Seed steps of uniform random actions, then one `agent.update` per agent step; an evaluation
of `eval_episodes` episodes with the policy's mean action at frame 0 and every
`eval_every_frames` frames; a checkpoint after each evaluation. Evaluations and these
checkpoints fall on episode ends (budgets are whole episodes), so a resumed run restarts a
fresh episode from exactly the state it saved: no evaluation point is lost or repeated. An
environment whose step info carries `success` (a bool, at every step: SAPIEN's) gets each
evaluation episode's `success_once` (some step succeeded) and `success_at_end` (its last step
did) in eval.csv as 1 or 0; for one that reports none (DMC) both cells are empty.

An agent whose config sets `pretrain_updates` N > 0 gets a pretraining phase: once the seed
steps are in the replay, before the first update and the next action, `agent.pretrain(replay,
i)` for i = 0..N-1 (representation-only updates); the counters keep how many are done, so a
stopped or resumed run neither repeats nor skips one, and status.json shows the count.

A `StopRequest` (the Slurm executor sets one from its preemption signal) is taken after the
agent step or pretraining update it interrupted (an evaluation in progress first finishes and
is checkpointed): the loop saves a checkpoint that also keeps the episode in progress (the
environment's own state, the observation, the episode's return and metric sums; the replay
keeps its open episode) and `train()` returns "stopped". A run resumed from it goes on with
the same episode exactly as if it had never stopped.

An agent with `recurrent = True` (SLAC; DRIBO and DreamerV2 later) acts from a state it carries
across an episode's steps: it is called as `agent.act(obs, sample=..., first=...,
prev_action=...)` at every step, the seed steps and evaluations included (`first` at each
reset, when `prev_action` is zeros; otherwise `prev_action` is the action executed last, the
random one in the seed steps, where what it returns is not executed). That state is never
checkpointed, so its checkpoints all fall on episode ends: a stop request waits for the
training episode in progress to end; the seed phase lasts until the first episode end at or
after the seed steps, and pretraining runs there, before the next episode's reset; updates
start with that episode. Its evaluations run in a fork of torch's RNG (`fork_rng`), so that
they leave the training that follows them unchanged.

The loop prints nothing: what it has done is in the run folder, status.json rewritten at each
training episode's end with the frames trained and that episode's frames/s, which the
executors' progress lines read (`harness.executors.progress`), and every 100 pretraining
updates with `pretrain_done` and `pretrain_total`.
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from algorithms import ALGORITHMS
from algorithms.common import compute
from algorithms.common.replay import Replay
from harness import store
from harness.config import ResolvedConfig
from tasks import TASKS, make_env
from tasks.rng import numpy_random_state, plain_random_state


class NonFiniteLoss(RuntimeError):
    pass


class StopRequest:
    """A request to checkpoint and stop, safe to make from a signal handler: `set()` only sets
    a flag (no lock, so a signal that interrupts it cannot deadlock), which the loop reads once
    per agent step and after each pretraining update."""

    def __init__(self) -> None:
        self.requested = False
        self.frame: int | None = None
        """The run's frame when the request came (None: before the loop started)."""
        self.counters: Counters | None = None
        """The counters of the run it stops; the loop sets them."""

    def set(self) -> None:
        if not self.requested:
            self.frame = self.counters.frame if self.counters is not None else None
        self.requested = True


@dataclass
class Counters:
    frame: int = 0
    step: int = 0
    episode: int = 0
    next_eval: int = 0
    eval_rows: list[dict] = field(default_factory=list)
    train_rows: int = 0
    pretrain_done: int = 0
    """The agent's pretraining updates done (`pretrain_updates`); 0 in older checkpoints."""


@dataclass
class Episode:
    """A training episode in progress: what a checkpoint taken in its middle keeps of it."""

    obs: np.ndarray
    start_frame: int
    ret: float = 0.0
    sums: dict[str, float] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0
    """Wall time spent in it before the last resume (for its frames per second)."""


def _plain(obj):
    """numpy arrays as tensors and numpy scalars as python numbers, recursively: what a
    checkpoint loaded with weights_only may hold."""
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(obj.copy())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_plain(v) for v in obj)
    return obj


def _arrays(obj):
    """The inverse of `_plain` for arrays: the tensors of a loaded checkpoint as numpy arrays."""
    if isinstance(obj, torch.Tensor):
        return obj.numpy()
    if isinstance(obj, dict):
        return {k: _arrays(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_arrays(v) for v in obj)
    return obj


def default_env_factory(cfg: ResolvedConfig, seed: int):
    return make_env(
        cfg.task,
        seed=seed,
        render_size=cfg.agent.render_size,
        frame_stack=cfg.agent.frame_stack,
        action_repeat=cfg.action_repeat,
        cameras=cfg.cameras,
    )


def default_agent_factory(cfg: ResolvedConfig, obs_shape, action_dim: int, device: torch.device):
    return ALGORITHMS[cfg.algo].agent(cfg.agent, obs_shape, action_dim, device)


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        from harness.errors import UserError

        raise UserError("--device cuda: no CUDA device is available; valid choices here: auto, cpu")
    return torch.device(name)


def check_compute(cfg: ResolvedConfig, device: torch.device) -> None:
    """A precision the device cannot run natively stops the run before anything is written."""
    try:
        compute.check_precision(cfg.train.precision, device)
    except ValueError as err:
        from harness.errors import UserError

        raise UserError(f"--set {err}") from None


def _rng_state() -> dict:
    """Every global RNG, as plain python values and CPU tensors."""
    state = {
        "python": random.getstate(),
        "numpy": plain_random_state(np.random.get_state()),
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict) -> None:
    random.setstate(state["python"])
    np.random.set_state(numpy_random_state(state["numpy"]))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def train(
    cfg: ResolvedConfig,
    path: Path,
    *,
    device: str = "auto",
    threads: int = 0,
    tensorboard: bool = False,
    make_env_fn: Callable = default_env_factory,
    make_agent_fn: Callable = default_agent_factory,
    stop: StopRequest | None = None,
) -> str:
    """Trains (or resumes, or skips) one run into `path`; returns "done", or "stopped" when
    `stop` was requested before the end (after a checkpoint to resume from)."""
    folder = store.RunFolder(path)
    config = cfg.to_dict()
    store.check_compatible(folder.path, config, sections=cfg.sections)
    with folder.lock():
        folder.remove_stale_temporaries()
        if folder.is_done():
            return "done"
        folder.check_resumable()
        dev = resolve_device(device)
        check_compute(cfg, dev)
        if threads > 0:
            torch.set_num_threads(threads)
        if folder.config() is None:
            folder.write_config(
                {"format": store.FORMAT_VERSION} | config | store.provenance(str(dev))
            )
        # An error propagates to the executor, which records it (RunFolder.mark_failed).
        run = _Run(cfg, folder, dev, tensorboard, make_env_fn, make_agent_fn, stop)
        try:
            return run.loop()
        finally:
            run.close()


class _Run:
    def __init__(self, cfg, folder, device, tensorboard, make_env_fn, make_agent_fn, stop) -> None:
        self.cfg, self.folder, self.device = cfg, folder, device
        spec = TASKS[cfg.task]
        self.steps_per_episode = spec.episode_frames // cfg.action_repeat
        self.total = cfg.train.frames
        self.every = cfg.train.eval_every_frames

        random.seed(cfg.seed)
        np.random.seed(cfg.seed)
        torch.manual_seed(cfg.seed)
        self.env = make_env_fn(cfg, cfg.seed)
        self.eval_env = make_env_fn(cfg, cfg.seed + 10_000)
        obs_shape = self.env.observation_space.shape
        self.action_dim = self.env.action_space.shape[0]
        self.agent = make_agent_fn(cfg, obs_shape, self.action_dim, device)
        compute.configure(self.agent, device, **compute.run_settings(cfg.train))
        self.recurrent = bool(getattr(self.agent, "recurrent", False))
        """The agent acts from a recurrent state (`Agent.act`): episodes are never cut."""
        self.replay = Replay(
            cfg.agent.replay_capacity,
            cfg.agent.frame_stack,
            self.steps_per_episode,
            self.action_dim,
            cfg.seed,
        )
        self.action_rng = np.random.default_rng(cfg.seed + 1)
        self.counters = Counters()
        self.episode: Episode | None = None
        self.pretrain_total = int(getattr(cfg.agent, "pretrain_updates", 0) or 0)
        """N: the agent's pretraining updates once the seed steps are done (0: none)."""
        self.train_columns = [*store.TRAIN_COLUMNS, *self.agent.metrics]
        self._restore()
        self._saved = self._position() if self.folder.has_checkpoint() else None
        """Where the last checkpoint this process saved or loaded stands (`_position`)."""
        self.stop = stop or StopRequest()
        self.stop.counters = self.counters
        self.writer = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            # Events after the checkpoint's frame belong to a future that is replayed; the
            # evaluation at that frame was logged before the checkpoint and stays.
            self.writer = SummaryWriter(
                str(self.folder.tensorboard_dir), purge_step=self.counters.frame + 1
            )
        self.status: dict = {}
        """What the last `write_status` wrote, for the progress written between them."""
        self.fps: float | None = None
        """The last training episode's frames per second in this process."""

    # -- checkpoints
    def _position(self) -> tuple[int, int]:
        """How far the run is: agent steps and pretraining updates (a stop in the pretraining
        moves the second alone)."""
        return self.counters.step, self.counters.pretrain_done

    def _restore(self) -> None:
        if not self.folder.has_checkpoint():
            return  # train() has refused to start over curves without a checkpoint
        # On the CPU: the replay and the RNG states are restored from CPU tensors, and the
        # agent copies its own tensors to its device.
        ckpt = self.folder.load_checkpoint(map_location="cpu")
        episode = ckpt.get("episode")  # None: the checkpoint fell on an episode's end
        if episode is not None and self.recurrent:
            # Its recurrent state is not in the checkpoint: the episode could not go on.
            raise RuntimeError("a recurrent agent's checkpoint keeps an episode in progress")
        self.agent.load_state_dict(ckpt["agent"])
        self.replay.load_state_dict(ckpt["replay"])
        self.env.set_rng_state(ckpt["env_rng"])
        self.action_rng.bit_generator.state = ckpt["action_rng"]
        _set_rng_state(ckpt["rng"])
        self.counters = Counters(**ckpt["counters"])
        if episode is not None:
            episode = _arrays(episode)
            self.env.set_state(episode.pop("env"))
            self.episode = Episode(**episode)
        # Rows written after the checkpoint belong to a future that is being replayed.
        self.folder.write_eval(self.counters.eval_rows)
        self.folder.keep_train_rows(self.counters.train_rows)

    def _checkpoint(self) -> None:
        c = self.counters
        episode = None
        if self.episode is not None:
            self._read_sums(self.episode)
            episode = {"env": self.env.get_state()} | vars(self.episode)
        ckpt = {
            "agent": self.agent.state_dict(),
            "replay": self.replay.state_dict(),
            "env_rng": self.env.get_rng_state(),
            "action_rng": self.action_rng.bit_generator.state,
            "rng": _rng_state(),
            # A return sums the task's rewards, numpy scalars: they are kept as python numbers.
            "counters": _plain(vars(c)),
            "episode": _plain(episode),
        }
        self.folder.save_checkpoint(ckpt)
        self._saved = self._position()
        # eval.csv follows the checkpoint: a kill between the two is repaired on resume.
        self.folder.write_eval(c.eval_rows)

    def write_status(self, state: str) -> None:
        """status.json after a checkpoint (and at the start and the end): `frames_done` is the
        checkpoint's frame, where a resume starts."""
        c = self.counters
        last = c.eval_rows[-1]["frame"] if c.eval_rows else None
        returns = [r["return"] for r in c.eval_rows if r["frame"] == last]
        self.status = {
            "state": state,
            "error": None,
            "frames_done": c.frame,
            "frames_total": self.total,
            "step": c.step,
            "last_eval_frame": last,
            "last_eval_return": float(np.mean(returns)) if returns else None,
        }
        self.write_progress()

    def write_progress(self) -> None:
        """status.json as the last `write_status` left it, with the frames trained so far and
        the last episode's frames/s (what the executors' progress lines show), and for an agent
        that pretrains, its pretraining updates done and their number."""
        progress = {"frames_trained": self.counters.frame, "fps": self.fps}
        if self.pretrain_total > 0:
            progress |= {
                "pretrain_done": self.counters.pretrain_done,
                "pretrain_total": self.pretrain_total,
            }
        self.folder.write_status(self.status | progress)

    # -- the loop
    def loop(self) -> str:
        """Trains to the budget ("done") or until a stop request is taken ("stopped")."""
        c = self.counters
        self.write_status("running")
        while True:
            if c.frame >= c.next_eval or (
                c.frame >= self.total and c.eval_rows[-1]["frame"] < c.frame
            ):
                self.evaluate()
                c.next_eval = c.frame + self.every
                self._checkpoint()
                self.write_status("running")
            if c.frame >= self.total:
                break
            if self.stop.requested or not self.train_episode():
                if self._saved != self._position():  # not saved where it stands
                    self._checkpoint()
                    self.write_status("running")
                return "stopped"
        self.write_status("done")
        return "done"

    def train_episode(self) -> bool:
        """Trains one episode, or the rest of the one a checkpoint kept; returns False when a
        stop request is taken in its middle, pretraining included (it stays open, for the
        checkpoint to keep). A recurrent agent's episode always runs to its end: a stop
        request waits for the loop to take it there, and its pretraining runs before the
        reset, so a stop in it leaves no episode open."""
        c, cfg, recurrent = self.counters, self.cfg, self.recurrent
        if self.episode is None:
            if (
                recurrent
                and c.step >= cfg.agent.seed_steps
                and c.pretrain_done < self.pretrain_total
            ):
                if not self.pretrain():
                    return False
            obs, _ = self.env.reset()
            self.replay.start_episode(self.env.last_frame)
            self.episode = Episode(obs=obs, start_frame=c.frame)
        ep, start = self.episode, time.perf_counter()
        # A recurrent agent's episode starts here (none is checkpointed open), so whether it is
        # one of the seed phase is known at its start: the seed phase ends with an episode.
        seeding = c.step < cfg.agent.seed_steps
        first, prev_action = True, np.zeros(self.action_dim, np.float32)
        done = False
        while not done:
            if (
                not recurrent
                and c.step >= cfg.agent.seed_steps
                and c.pretrain_done < self.pretrain_total
            ):
                began = time.perf_counter()
                finished = self.pretrain()
                start += time.perf_counter() - began  # the episode's frames/s leaves it out
                if not finished:
                    ep.seconds += time.perf_counter() - start
                    return False
            if recurrent:
                # Called in the seed steps too, so that its state has seen the whole episode.
                action = self._act(ep.obs, sample=True, first=first, prev_action=prev_action)
                if seeding:
                    action = self._random_action()
            elif c.step < cfg.agent.seed_steps:
                action = self._random_action()
            else:
                action = self._act(ep.obs, sample=True)
            ep.obs, reward, terminated, truncated, info = self.env.step(action)
            if recurrent:
                first, prev_action = False, np.array(action, np.float32)
            done = terminated or truncated
            self.replay.add(action, reward, info["discount"], self.env.last_frame, done)
            ep.ret += reward
            c.step += 1
            c.frame = ep.start_frame + info["frames"]
            if (not seeding) if recurrent else c.step > cfg.agent.seed_steps:
                # Metrics may be tensors on the agent's device: summed there (in float64) and
                # read once, at the episode's end, so that no update waits for the device.
                for key, value in self.agent.update(self.replay, c.step).items():
                    if isinstance(value, torch.Tensor):
                        value = value.detach().double()
                    elif not math.isfinite(value):
                        raise NonFiniteLoss(f"{key}={value} at step {c.step} (frame {c.frame})")
                    ep.sums[key] = ep.sums.get(key, 0.0) + value
                    ep.counts[key] = ep.counts.get(key, 0) + 1
            if self.stop.requested and not done and not recurrent:
                ep.seconds += time.perf_counter() - start
                return False
        self.episode = None
        self._read_sums(ep)
        c.episode += 1
        fps = (c.frame - ep.start_frame) / max(ep.seconds + time.perf_counter() - start, 1e-9)
        row = {
            "frame": c.frame,
            "step": c.step,
            "episode": c.episode,
            "episode_return": ep.ret,
            "fps": fps,
        }
        row |= {k: ep.sums[k] / ep.counts[k] for k in ep.sums}
        self._append_train_row(row)
        self.fps = fps
        self.write_progress()
        if self.writer:
            for key, value in row.items():
                if key not in ("frame", "step", "episode"):
                    self.writer.add_scalar(f"train/{key}", value, c.frame)
        return True

    def _act(self, obs: np.ndarray, **kwargs) -> np.ndarray:
        """The agent's action, under torch.inference_mode where the run asks for it (the
        agents act under no_grad already; inference mode also skips autograd's version
        counting)."""
        if self.cfg.train.inference_mode:
            with torch.inference_mode():
                return self.agent.act(obs, **kwargs)
        return self.agent.act(obs, **kwargs)

    def _read_sums(self, ep: Episode) -> None:
        """The episode's metric sums as python floats (one read from the device), each
        checked: a non-finite one fails the run."""
        keys = list(ep.sums)
        values = [ep.sums[k] for k in keys]
        if any(isinstance(v, torch.Tensor) for v in values):
            device = next(v.device for v in values if isinstance(v, torch.Tensor))
            values = torch.stack(
                [torch.as_tensor(v, dtype=torch.float64, device=device) for v in values]
            )
            values = values.cpu().tolist()
        ep.sums = dict(zip(keys, map(float, values)))
        c = self.counters
        for key, value in ep.sums.items():
            if not math.isfinite(value):
                raise NonFiniteLoss(
                    f"{key}={value / ep.counts[key]} (mean) in the training episode ending at "
                    f"step {c.step} (frame {c.frame})"
                )

    def _random_action(self) -> np.ndarray:
        """A seed step's uniform random action."""
        return self.action_rng.uniform(-1.0, 1.0, self.action_dim).astype(np.float32)

    def pretrain(self) -> bool:
        """The agent's pretraining updates still to do, after the seed steps (for a recurrent
        agent, at the episode end that ends them) and before the first update; returns False when a stop request is taken after one of them (the
        checkpoint keeps how many are done). status.json follows every 100."""
        c, total = self.counters, self.pretrain_total
        self.write_progress()
        while c.pretrain_done < total:
            i = c.pretrain_done
            metrics = self.agent.pretrain(self.replay, i)
            for key, value in metrics.items():
                value = float(value)  # a 0-d tensor is read here: pretraining is short
                if not math.isfinite(value):
                    raise NonFiniteLoss(
                        f"{key}={value} in pretraining update {i} of {total} "
                        f"(step {c.step}, frame {c.frame})"
                    )
            c.pretrain_done = i + 1
            if c.pretrain_done % 100 == 0 or c.pretrain_done == total:
                self.write_progress()
            if self.stop.requested:
                return False  # the loop's checkpoint and status follow
        return True

    def _append_train_row(self, row: dict) -> None:
        self.folder.append_train(self.train_columns, row)
        self.counters.train_rows += 1

    def evaluate(self) -> None:
        if not self.recurrent:
            self._evaluate()
            return
        # A recurrent agent may draw from torch's RNG even when it does not sample (a filter
        # over its latent state): in a fork of it, an evaluation leaves the training that
        # follows unchanged (which starts a fresh episode, so the agent's state is reset too).
        cuda = []
        if self.device.type == "cuda":
            index = self.device.index
            cuda = [torch.cuda.current_device() if index is None else index]
        with torch.random.fork_rng(devices=cuda, device_type="cuda"):
            self._evaluate()

    def _evaluate(self) -> None:
        c, recurrent = self.counters, self.recurrent
        returns = []
        for k in range(self.cfg.train.eval_episodes):
            # Each evaluation episode has its own seed: the returns depend on the agent alone.
            obs, _ = self.eval_env.reset(seed=self.cfg.seed * 100_003 + c.frame + k)
            total, length, done = 0.0, 0, False
            success: list[bool] = []  # each step's info["success"], where the env reports it
            first, prev_action = True, np.zeros(self.action_dim, np.float32)
            while not done:
                if recurrent:
                    action = self._act(obs, sample=False, first=first, prev_action=prev_action)
                    first, prev_action = False, np.array(action, np.float32)
                else:
                    action = self._act(obs, sample=False)
                obs, reward, terminated, truncated, info = self.eval_env.step(action)
                total += reward
                length += 1
                done = terminated or truncated
                if "success" in info:
                    success.append(bool(info["success"]))
            row = {"frame": c.frame, "episode": k, "return": total, "length": length}
            if success:  # otherwise (DMC) eval.csv leaves both cells empty
                row |= {"success_once": int(any(success)), "success_at_end": int(success[-1])}
            c.eval_rows.append(row)
            returns.append(total)
        if self.writer:
            self.writer.add_scalar("eval/return", float(np.mean(returns)), c.frame)

    def close(self) -> None:
        if self.writer:
            self.writer.close()
        for env in (self.env, self.eval_env):
            env.close()
