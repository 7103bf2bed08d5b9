"""Resolving a run's full config from algorithm, task, preset and `--set` overrides.

Order of precedence, lowest first: the dataclass defaults (each paper's settings), the preset's
loop settings (`TRAIN_PRESETS`), the algorithm's preset (`PRESETS`), the algorithm's per-task
settings (`TASK_OVERRIDES`, under every preset), the algorithm's per-task settings under this
preset alone (`AlgorithmEntry.preset_task_overrides`), the named reading of the method that
`--set reading=NAME` picks (`AlgorithmEntry.readings`), `--frames`, `--set`. Each layer may set
loop keys (`TrainConfig`) and agent keys alike. The resolved config is frozen and never mutated
afterwards.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import types
import typing
from dataclasses import dataclass
from functools import cache

from algorithms import ALGORITHMS, AlgorithmEntry
from algorithms.common.compute import PRECISIONS
from harness.errors import UserError
from tasks import SUITES, TASKS

PRESET_NAMES = ("paper", "cpu", "debug")


@dataclass(frozen=True)
class TrainConfig:
    """The loop's settings; budgets are environment frames (simulator steps)."""

    frames: int = 500_000
    """Training budget in environment frames (the SMuCo paper trains for 500k steps)."""
    eval_every_frames: int = 10_000
    """Frames between evaluations (a multiple of the episode's frames; RAD and DrQ use 10k)."""
    eval_episodes: int = 10
    """Episodes per evaluation, with the policy's mean action (RAD and DrQ use 10)."""
    action_repeat: int = 0
    """Simulator steps per agent step; 0 takes the task table's value."""
    cameras: tuple[int, ...] = ()
    """The task model's cameras rendered as the observation's views, by MuJoCo camera id, in
    this order (`--set cameras=0,1`: cheetah's side and back); empty takes the task table's
    cameras ((0,) for every DMC task). config.json keeps this setting here and the cameras
    rendered at its top level (`cameras`)."""
    precision: str = "fp32"
    """Number precision of every network's forward pass: 'fp32', or 'bf16' (autocast, fp32
    outputs; losses, targets, optimizer state and replay stay fp32), refused on a device
    without native bf16 (`algorithms/common/compute.py`)."""
    channels_last: bool = False
    """Conv weights stored NHWC (channels last), the layout of oneDNN's and cuDNN's fastest
    conv kernels."""
    compile: bool = False
    """torch.compile each network's forward and backward (compiled at the first update)."""
    inference_mode: bool = dataclasses.field(default=False, metadata={"result": False})
    """Act (training and evaluation) under torch.inference_mode rather than no_grad alone:
    the same actions."""

    def __post_init__(self) -> None:
        for name in ("frames", "eval_every_frames", "eval_episodes"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}={getattr(self, name)} must be > 0")
        if self.action_repeat < 0:
            raise ValueError(f"action_repeat={self.action_repeat} must be >= 0")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision={self.precision!r}; valid: {', '.join(PRECISIONS)}")
        if any(c < 0 for c in self.cameras):
            raise ValueError(f"cameras={_ids(self.cameras)}: camera ids must be >= 0")


def _ids(cameras: tuple[int, ...]) -> str:
    """Camera ids as `--set cameras=` takes them."""
    return ",".join(map(str, cameras))


TRAIN_PRESETS: dict[str, dict] = {
    "paper": {},
    # 300k frames: where DrQ's and RAD's cpu presets leave the plateau near 200 on
    # cartpole-swingup that every pixel agent here reaches by 50k (docs/validation.md).
    "cpu": {"frames": 300_000, "eval_every_frames": 10_000, "eval_episodes": 5},
    "debug": {"frames": 2_000, "eval_every_frames": 1_000, "eval_episodes": 1},
}


@cache
def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings of a dataclass (the string right after each field)."""
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for node, nxt in zip(body, body[1:]):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def field_types(cls: type) -> dict[str, type]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def parse_value(key: str, text: str, kind: type):
    """Parses the text of `--set key=text` as the field's type."""
    origin = typing.get_origin(kind)
    if origin in (typing.Union, types.UnionType):
        kind = next(a for a in typing.get_args(kind) if a is not type(None))
    try:
        if kind is bool:
            lowered = text.lower()
            if lowered not in ("true", "false", "1", "0", "yes", "no"):
                raise ValueError
            return lowered in ("true", "1", "yes")
        if kind is int:
            return int(text.replace("_", ""))
        if kind is float:
            return float(text)
        if kind is str:
            return text
        if typing.get_origin(kind) is tuple:
            (elem, *_) = typing.get_args(kind)
            return tuple(parse_value(key, t, elem) for t in text.split(",") if t)
    except ValueError:
        raise UserError(
            f"--set {key}={text}: {text!r} is not a valid {getattr(kind, '__name__', kind)}"
        ) from None
    raise UserError(f"--set {key}: fields of type {kind} cannot be set from the command line")


def parse_overrides(pairs: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise UserError(f"--set {pair!r}: expected key=value")
        out[key.strip()] = value.strip()
    return out


@dataclass(frozen=True)
class ResolvedConfig:
    algo: str
    task: str
    seed: int
    preset: str
    train: TrainConfig
    agent: object
    overrides: dict
    variant: str = ""
    """A sweep's label for this point of its grid (empty for a plain run)."""

    @property
    def suite(self) -> str:
        return TASKS[self.task].suite

    @property
    def action_repeat(self) -> int:
        return self.train.action_repeat or TASKS[self.task].action_repeat

    @property
    def cameras(self) -> tuple[int, ...]:
        """The cameras rendered as views: `train.cameras`, else the task table's."""
        return self.train.cameras or TASKS[self.task].cameras

    @property
    def sections(self) -> dict[str, type]:
        """The config dataclass of each section of `to_dict` (the store's identity check reads
        their defaults and field metadata)."""
        return {"train": type(self.train), "agent": type(self.agent)}

    def to_dict(self) -> dict:
        spec = TASKS[self.task]
        return {
            "algo": self.algo,
            "task": self.task,
            "suite": self.suite,
            "seed": self.seed,
            "preset": self.preset,
            "variant": self.variant,
            "train": dataclasses.asdict(self.train) | {"action_repeat": self.action_repeat},
            "agent": dataclasses.asdict(self.agent),
            "overrides": dict(self.overrides),
            "cameras": list(self.cameras),
            "return_range": list(spec.return_range),
            "episode_frames": spec.episode_frames,
        }


def check_names(algos: list[str], preset: str) -> None:
    for algo in algos:
        if algo not in ALGORITHMS:
            raise UserError(
                f"unknown algorithm {algo!r}; valid algorithms: {', '.join(ALGORITHMS)}"
            )
    if preset not in PRESET_NAMES:
        raise UserError(f"unknown preset {preset!r}; valid presets: {', '.join(PRESET_NAMES)}")


def check_tasks(tasks: list[str] | None, suites: list[str] | None) -> list[str]:
    """Task ids from `--task` and `--suite`, in order, without repeats."""
    out: list[str] = []
    for suite in suites or []:
        if suite not in SUITES:
            raise UserError(f"unknown suite {suite!r}; valid suites: {', '.join(SUITES)}")
        out.extend(SUITES[suite])
    for task in tasks or []:
        if task not in TASKS:
            raise UserError(f"unknown task {task!r}; valid tasks: {', '.join(TASKS)}")
        out.append(task)
    if not out:
        raise UserError(
            f"no task given; use --task with one of: {', '.join(TASKS)} or --suite {'|'.join(SUITES)}"
        )
    return list(dict.fromkeys(out))


def check_preset_task_overrides(algo: str, entry: AlgorithmEntry) -> None:
    """The preset names, task ids and keys of an algorithm's `preset_task_overrides` exist."""
    table = entry.preset_task_overrides
    keys = [*field_types(TrainConfig), *field_types(entry.config)] if table else []
    for preset, tasks in table.items():
        if preset not in PRESET_NAMES:
            raise UserError(
                f"{algo}: preset_task_overrides names unknown preset {preset!r}; "
                f"valid presets: {', '.join(PRESET_NAMES)}"
            )
        for task, settings in tasks.items():
            if task not in TASKS:
                raise UserError(
                    f"{algo}: preset_task_overrides[{preset!r}] names unknown task {task!r}; "
                    f"valid tasks: {', '.join(TASKS)}"
                )
            for key in settings:
                if key not in keys:
                    raise UserError(
                        f"{algo}: preset_task_overrides[{preset!r}][{task!r}] sets unknown "
                        f"config key {key!r}; valid keys: {', '.join(keys)}"
                    )


def _default_reading(entry: AlgorithmEntry) -> str:
    return next(f.default for f in dataclasses.fields(entry.config) if f.name == "reading")


def resolve(
    algo: str,
    task: str,
    seed: int,
    preset: str,
    frames: int | None = None,
    overrides: dict[str, str] | None = None,
) -> ResolvedConfig:
    check_names([algo], preset)
    check_tasks([task], None)
    entry = ALGORITHMS[algo]
    check_preset_task_overrides(algo, entry)
    train_types, agent_types = field_types(TrainConfig), field_types(entry.config)
    overrides = dict(overrides or {})
    for key in overrides:
        if key not in train_types and key not in agent_types:
            valid = ", ".join([*train_types, *agent_types])
            raise UserError(f"unknown config key {key!r} for {algo}; valid keys: {valid}")

    train_values: dict = dict(TRAIN_PRESETS[preset])
    agent_values: dict = {}
    layers = (
        entry.presets.get(preset, {}),
        entry.task_overrides.get(task, {}),
        entry.preset_task_overrides.get(preset, {}).get(task, {}),
    )
    if entry.readings:
        reading = overrides.get("reading", _default_reading(entry))
        if reading not in entry.readings:
            raise UserError(
                f"--set reading={reading}: unknown reading of {algo}; valid readings: "
                f"{', '.join(entry.readings)}"
            )
        layers += (entry.readings[reading],)
    for layer in layers:
        for key, value in layer.items():
            (train_values if key in train_types else agent_values)[key] = value
    if frames is not None:
        train_values["frames"] = frames
    parsed: dict = {}
    for key, text in overrides.items():
        kind = train_types.get(key) or agent_types[key]
        parsed[key] = parse_value(key, text, kind)
        (train_values if key in train_types else agent_values)[key] = parsed[key]
    try:
        train = TrainConfig(**train_values)
        agent = entry.config(**agent_values)
    except ValueError as err:
        raise UserError(f"{algo} on {task}: {err}") from None
    resolved = ResolvedConfig(algo, task, seed, preset, train, agent, parsed)
    _check_grid(resolved)
    _check_cameras(resolved)
    return resolved


def _check_cameras(cfg: ResolvedConfig) -> None:
    """Cameras set off the task table's exist in the task's model (which is loaded to count
    them only then, so that the usual resolve needs no MuJoCo)."""
    spec = TASKS[cfg.task]
    if not cfg.train.cameras:
        return
    if spec.suite != "dmc":
        settings = ", ".join(t for t in TASKS if TASKS[t].domain == spec.domain)
        raise UserError(
            f"--set cameras={_ids(cfg.train.cameras)}: {cfg.task}'s cameras are its view "
            f"setting's ({','.join(map(str, spec.cameras))}); cameras applies to DMC tasks "
            f"only; choose the setting by task id: {settings}"
        )
    from tasks.dmc import camera_count, check_cameras

    try:
        check_cameras(spec, cfg.train.cameras, camera_count(spec))
    except ValueError as err:
        raise UserError(f"--set {err}") from None


def _check_grid(cfg: ResolvedConfig) -> None:
    """Evaluations and checkpoints happen at episode ends: budgets must be whole episodes."""
    spec = TASKS[cfg.task]
    ep = spec.episode_frames
    if spec.episode_frames % cfg.action_repeat:
        raise UserError(f"action_repeat={cfg.action_repeat} must divide the episode's {ep} frames")
    for name in ("frames", "eval_every_frames"):
        value = getattr(cfg.train, name)
        if value % ep:
            raise UserError(
                f"{name}={value} must be a multiple of the episode length ({ep} frames)"
            )
