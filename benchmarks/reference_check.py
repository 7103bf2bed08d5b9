"""Fidelity check of our DrQ and RAD against their authors' reference code, one update each.

python benchmarks/reference_check.py --algo drq --reference PATH  # a checkout of denisyarats/drq
python benchmarks/reference_check.py --algo rad --reference PATH  # a checkout of MishaLaskin/rad
    [--action-dim 6] [--seed 0] [--tol 1e-9]

Nothing of the reference is part of this repository: the script imports `drq.py` (DrQAgent) or
`curl_sac.py` (RadSacAgent) from PATH at run time. It builds our agent with a small config (batch
8, 64 hidden units; the paper's 84 px and 4 conv layers of 32 filters, which drq.py hardcodes),
the reference agent with the same hyperparameters, copies our weights into it by an explicit
name map (every parameter mapped, shapes equal, else it stops), moves both to float64 and runs
one full `update` of each at step 2 (critic, actor, temperature and target updates all run) on
the same batch, where

- the augmentation is drawn once here and handed to both: DrQ's M = 2 shifts of the observation
  and K = 2 of the next one (replicate-pad 4, random crop back), RAD's crops of 100 px to 84. Both
  references augment in their replay buffer, so a stand-in buffer returns the views; ours
  augments inside `update`, so `random_shift` (algorithms.drq) and `random_crop` (algorithms.rad)
  are replaced for the call by a function returning the views in order, checking each input;
- the policy noise is drawn once: `torch.randn_like` (ours, RAD's actor) and torch.distributions'
  `_standard_normal` (DrQ's SquashedNormal.rsample) return the draws in order;
- the optimizers' `step` records the gradients it would apply and leaves the parameters alone,
  so the three losses are taken at the same parameters; the target networks start off the online
  ones, so the soft update and any online/target mix-up show.
Before that it checks that our `random_shift` / `random_crop` (and RAD's `data_augs.random_crop`)
return windows of the (replicate-padded) input, which is what the shared views are.

Stand-ins put into sys.modules before the import:
- `hydra` (DrQ, always): drq.py builds its networks with `hydra.utils.instantiate(cfg)`; ours
  calls cfg(), and the script passes `functools.partial` constructors as the configs.
- `gym`, `skimage.util.shape` (both), `scipy.linalg` (DrQ), `matplotlib.pyplot` (RAD), only if
  not installed: the references' utils.py and data_augs.py import them for environment wrappers,
  replay buffers and plots, none of which runs here; any attribute is a class that refuses to be
  built. kornia (the DrQ shift) and dmc2gym are never imported: they live in replay_buffer.py
  and train.py.
Our ConvTrunk casts its input with `.float()`; for float64 the script runs it in its weights'
dtype instead, after checking on the batch that in float32 this is bitwise our forward. Where
rows differ, the reference is run again with its known update differences neutralized: DrQ's
`drq.F.mse_loss` divided by M (its critic loss then averages the M shifts, as ours does), RAD's
`curl_sac.squash` with the exact tanh log-det (as ours); a row that agrees then is explained.

Output: the reference's path and git commit, then a markdown table of quantity, ours,
reference, relative difference |a - b| / max(|b|, 1e-12) (for a tensor: norm of the difference
over the reference's norm; the ours/reference columns then hold the norms) and the largest
elementwise absolute difference; then the details where the codebases differ (file and
function on both sides, and whether it changes numbers) or were checked to agree; then, if rows
differ, those rows rerun with the reference's known update differences neutralized, and a
RESULT line. Exit status 0 when every row is within --tol (float64 rounding here is about
1e-15) or is explained: an update row that agrees in the aligned run, a settings row listed in
KNOWN_SETTINGS (DrQ's conv init); 1 otherwise, the RESULT line naming the rows that differ.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib
import math
import subprocess
import sys
import types
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

import algorithms.drq
import algorithms.rad
from algorithms import ALGORITHMS
from algorithms.common.encoder import ConvTrunk
from algorithms.common.pixel_sac import PixelSACNets

Agent = algorithms.drq.DrQAgent | algorithms.rad.RADAgent
Grads = dict[str, dict[str, torch.Tensor]]
"""Loss name -> our parameter name -> the gradient that loss's optimizer step applies."""

TINY = 1e-12
STEP = 2
"""The agent step of the update: even, so both sides also update actor, temperature, targets."""
SMALL = {"batch_size": 8, "hidden_dim": 64}
"""Overrides of the algorithm's (paper) defaults, small enough for one CPU thread."""
REFERENCE = {"drq": ("drq", "denisyarats/drq"), "rad": ("curl_sac", "MishaLaskin/rad")}
OPTIONAL = {
    "drq": ("gym", "scipy.linalg", "skimage.util.shape"),
    "rad": ("gym", "skimage.util.shape", "matplotlib.pyplot"),
}
"""What the references' utils.py and data_augs.py import for code this check does not run."""
GROUPS = {
    "encoder": ("trunk", "critic_head"),
    "critic": ("critic",),
    "actor": ("actor_head", "actor"),
    "log_alpha": ("log_alpha",),
    "target encoder": ("target_trunk", "target_head"),
    "target critic": ("target_critic",),
}
"""Parameter groups, by the first component of our parameter names."""


def group_of(name: str) -> str:
    first = name.split(".")[0]
    return next(group for group, heads in GROUPS.items() if first in heads)


# --- importing the reference -------------------------------------------------------------------


class _Absent(types.ModuleType):
    """A module the reference imports for code this check never runs. Any attribute is a class
    that refuses to be built; subclassing it (utils.FrameStack(gym.Wrapper)) works."""

    def __getattr__(self, attr: str) -> type:
        if attr.startswith("__"):
            raise AttributeError(attr)
        name = f"{self.__name__}.{attr}"

        def refuse(*args: object, **kwargs: object) -> None:
            raise RuntimeError(f"{name} is a stand-in of reference_check: not installed")

        return type(attr, (), {"__init__": refuse})


def _stand_in_if_missing(dotted: str) -> list[str]:
    """Registers _Absent modules for `dotted` and its parents from the first one that does not
    import; returns the names registered."""
    parts = dotted.split(".")
    for i in range(len(parts)):
        name = ".".join(parts[: i + 1])
        try:
            importlib.import_module(name)
        except ImportError:
            missing = [".".join(parts[: j + 1]) for j in range(i, len(parts))]
            for child in missing:
                sys.modules[child] = _Absent(child)
                parent, _, leaf = child.rpartition(".")
                if parent:
                    setattr(sys.modules[parent], leaf, sys.modules[child])
            return missing
    return []


def _hydra_stand_in() -> None:
    hydra, hydra_utils = types.ModuleType("hydra"), types.ModuleType("hydra.utils")
    hydra_utils.instantiate = lambda config: config()
    hydra.utils = hydra_utils
    sys.modules.update({"hydra": hydra, "hydra.utils": hydra_utils})


def load_reference(algo: str, path: Path) -> tuple[types.ModuleType, list[str]]:
    """The reference's agent module imported from `path`, and the stand-ins registered."""
    module_name, repo = REFERENCE[algo]
    path = path.resolve()
    if not (path / f"{module_name}.py").is_file():
        raise SystemExit(
            f"{path} has no {module_name}.py: --reference must be a checkout of {repo}"
        )
    stand_ins = [name for dotted in OPTIONAL[algo] for name in _stand_in_if_missing(dotted)]
    if algo == "drq":
        _hydra_stand_in()
        stand_ins.append("hydra (always)")
    sys.path.insert(0, str(path))
    module = importlib.import_module(module_name)
    for imported in (module, sys.modules["utils"]):
        if Path(imported.__file__).resolve().parent != path:
            raise RuntimeError(f"{imported.__name__} came from {imported.__file__}, not {path}")
    return module, stand_ins


def commit_of(path: Path) -> str:
    def git(*args: str) -> str:
        done = subprocess.run(["git", "-C", str(path), *args], capture_output=True, text=True)
        return done.stdout.strip() if done.returncode == 0 else ""

    if not git("rev-parse", "HEAD") or Path(git("rev-parse", "--show-toplevel")) != path.resolve():
        return "unknown (not a git checkout)"
    dirty = " (with uncommitted changes)" if git("status", "--porcelain") else ""
    return git("rev-parse", "HEAD") + dirty


# --- building both agents ----------------------------------------------------------------------


def our_agent(algo: str, cfg: Any, action_dim: int, seed: int) -> Agent:
    torch.manual_seed(seed)
    obs_shape = (1, 3 * cfg.frame_stack, cfg.render_size, cfg.render_size)
    return ALGORITHMS[algo].agent(cfg, obs_shape, action_dim, torch.device("cpu"))


def reference_agent(algo: str, module: types.ModuleType, cfg: Any, action_dim: int) -> Any:
    """The reference agent with our config's hyperparameters (its own defaults for the rest)."""
    channels, action_shape = 3 * cfg.frame_stack, (action_dim,)
    if algo == "drq":
        hardcoded = (cfg.render_size, cfg.num_layers, cfg.num_filters, cfg.q_augs, cfg.target_augs)
        if hardcoded != (84, 4, 32, 2, 2):
            raise ValueError("drq.py hardcodes 84 px, 4 conv layers of 32 filters, K = M = 2")
        obs_shape = (channels, 84, 84)
        encoder = functools.partial(module.Encoder, obs_shape, cfg.feature_dim)
        critic = functools.partial(module.Critic, encoder, action_shape, cfg.hidden_dim, 2)
        bounds = (cfg.log_std_min, cfg.log_std_max)
        actor = functools.partial(module.Actor, encoder, action_shape, cfg.hidden_dim, 2, bounds)
        return module.DRQAgent(
            obs_shape,
            action_shape,
            (-1.0, 1.0),
            torch.device("cpu"),
            encoder,
            critic,
            actor,
            discount=cfg.discount,
            init_temperature=cfg.init_temperature,
            lr=cfg.lr,
            actor_update_frequency=cfg.actor_update_every,
            critic_tau=cfg.critic_tau,
            critic_target_update_frequency=cfg.target_update_every,
            batch_size=cfg.batch_size,
        )
    return module.RadSacAgent(
        obs_shape=(channels, cfg.image_size, cfg.image_size),
        action_shape=action_shape,
        device=torch.device("cpu"),
        hidden_dim=cfg.hidden_dim,
        discount=cfg.discount,
        init_temperature=cfg.init_temperature,
        alpha_lr=cfg.alpha_lr,
        alpha_beta=cfg.alpha_beta,
        actor_lr=cfg.lr,
        actor_log_std_min=cfg.log_std_min,
        actor_log_std_max=cfg.log_std_max,
        actor_update_freq=cfg.actor_update_every,
        critic_lr=cfg.lr,
        critic_tau=cfg.critic_tau,
        critic_target_update_freq=cfg.target_update_every,
        encoder_feature_dim=cfg.feature_dim,
        encoder_tau=cfg.encoder_tau,
        num_layers=cfg.num_layers,
        num_filters=cfg.num_filters,
        log_interval=1,
        data_augs="crop",
    )


def _weight_and_bias(ref: str, ours: str) -> dict[str, str]:
    return {f"{ref}.{p}": f"{ours}.{p}" for p in ("weight", "bias")}


def _mlp(ref: str, ours: str) -> dict[str, str]:
    """Both sides' MLPs: Linear layers at 0, 2 and 4 of a Sequential, ReLUs between."""
    return {
        k: v for i in (0, 2, 4) for k, v in _weight_and_bias(f"{ref}.{i}", f"{ours}.{i}").items()
    }


def reference_names(algo: str, num_layers: int) -> dict[str, str]:
    """Reference parameter name -> ours. Our conv trunk is a Sequential with a ReLU after each
    conv; our heads are Sequential(Linear, LayerNorm[, Tanh])."""
    fc, ln, q = ("head.0", "head.1", "Q{}") if algo == "drq" else ("fc", "ln", "Q{}.trunk")
    names = {"log_alpha": "log_alpha"}
    encoders = (
        ("critic", "trunk", "critic_head"),
        ("actor", "trunk", "actor_head"),  # the reference ties these convs to the critic's
        ("critic_target", "target_trunk", "target_head"),
    )
    for ref, trunk, head in encoders:
        for i in range(num_layers):
            names |= _weight_and_bias(f"{ref}.encoder.convs.{i}", f"{trunk}.convs.{2 * i}")
        names |= _weight_and_bias(f"{ref}.encoder.{fc}", f"{head}.net.0")
        names |= _weight_and_bias(f"{ref}.encoder.{ln}", f"{head}.net.1")
    for ref, ours in (("critic", "critic"), ("critic_target", "target_critic")):
        for n in (1, 2):
            names |= _mlp(f"{ref}.{q.format(n)}", f"{ours}.q{n}")
    return names | _mlp("actor.trunk", "actor.net")


def reference_params(agent: Any) -> dict[str, torch.Tensor]:
    """The compared networks' parameters: actor, critic, target critic and log_alpha (RAD's
    unused CURL.W, encoder and CPC optimizers are left out)."""
    params = {"log_alpha": agent.log_alpha}
    for side in ("actor", "critic", "critic_target"):
        params |= {f"{side}.{n}": p for n, p in getattr(agent, side).named_parameters()}
    return params


def copy_params(
    src: Mapping[str, torch.Tensor], dst: Mapping[str, torch.Tensor], names: Mapping[str, str]
) -> None:
    """dst[d] <- src[names[d]] for all d. Raises ValueError unless `names` maps every name of
    dst onto a name of src, uses every name of src, and the shapes agree."""
    used = set(names.values())
    problems = [f"{d} is not mapped" for d in dst if d not in names]
    problems += [f"{d} (mapped) does not exist" for d in names if d not in dst]
    problems += [f"{s} (mapped from) does not exist" for s in used if s not in src]
    problems += [f"{s} is mapped to nothing" for s in src if s not in used]
    problems += [
        f"{d} {tuple(dst[d].shape)} <- {s} {tuple(src[s].shape)}"
        for d, s in names.items()
        if d in dst and s in src and dst[d].shape != src[s].shape
    ]
    if problems:
        raise ValueError("parameter map: " + "; ".join(problems))
    with torch.no_grad():
        for d, s in names.items():
            dst[d].copy_(src[s])


def names_by_id(params: Mapping[str, torch.Tensor], names: Mapping[str, str]) -> dict[int, str]:
    """id(parameter) -> our name. Raises if two distinct tensors map to one of our parameters
    (the reference would then train two copies of what ours shares)."""
    by_id: dict[int, str] = {}
    tensor_of: dict[str, torch.Tensor] = {}
    for name, p in params.items():
        ours = names[name]
        if ours in tensor_of and tensor_of[ours] is not p:
            raise ValueError(f"{name} is a separate tensor, but ours shares {ours}")
        tensor_of[ours] = p
        by_id[id(p)] = ours
    return by_id


def float64_with_distinct_targets(nets: PixelSACNets, seed: int) -> None:
    """Moves our networks to float64 and moves the targets off the online weights."""
    nets.double()
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in nets.named_parameters():
            if group_of(name).startswith("target"):
                p.add_(0.01 * torch.randn(p.shape, generator=gen, dtype=p.dtype))


def _trunk_forward(self: ConvTrunk, obs: torch.Tensor) -> torch.Tensor:
    """ConvTrunk.forward in the dtype of its weights (ours casts with .float())."""
    return self.convs(obs.to(next(self.parameters()).dtype) / 255.0)


def check_trunk_cast(trunk: ConvTrunk, *inputs: torch.Tensor) -> None:
    """Raises unless, with float32 weights, _trunk_forward is bitwise our ConvTrunk.forward."""
    with torch.no_grad():
        for x in inputs:
            if not torch.equal(trunk(x), _trunk_forward(trunk, x)):
                raise RuntimeError("ConvTrunk.forward changed: update _trunk_forward to match")


def off_centre_nonzeros(module: nn.Module) -> float:
    """The share of a module's conv weights off the kernel centre that are not zero (0 for the
    delta-orthogonal init of SAC-AE)."""
    w = torch.cat(
        [m.weight.detach().flatten(0, 1) for m in module.modules() if isinstance(m, nn.Conv2d)]
    )
    off = torch.ones(w.shape[-2:], dtype=torch.bool)
    off[w.shape[-2] // 2, w.shape[-1] // 2] = False
    return (w[:, off] != 0).double().mean().item()


# --- one update on each side -------------------------------------------------------------------


@dataclass(frozen=True)
class Inputs:
    """One batch as our replay returns it, and the views and policy noise both sides get."""

    batch: dict[str, np.ndarray]
    """obs, next_obs: (B, 1, C, H, W) uint8; action: (B, A); reward, discount (= not done): (B,)."""
    obs_views: list[torch.Tensor]
    """Float64 (B, C, h, w) in [0, 255]: DrQ's M shifts of obs, RAD's crop."""
    next_views: list[torch.Tensor]
    """DrQ's K shifts of next_obs, RAD's crop."""
    noise: list[torch.Tensor]
    """Standard normal (B, A) draws of the policy, in order: one per next view, then the actor's."""


def window(x: torch.Tensor, size: int, gen: torch.Generator) -> torch.Tensor:
    """Per image, the size x size window at offsets drawn uniformly over all positions."""
    n, _, h, w = x.shape
    rows = torch.randint(0, h - size + 1, (n,), generator=gen).tolist()
    cols = torch.randint(0, w - size + 1, (n,), generator=gen).tolist()
    return torch.stack(
        [x[i, :, r : r + size, c : c + size] for i, (r, c) in enumerate(zip(rows, cols))]
    )


def make_inputs(algo: str, cfg: Any, action_dim: int, seed: int) -> Inputs:
    rng = np.random.default_rng(seed)
    b, size = cfg.batch_size, cfg.render_size
    shape = (b, 1, 3 * cfg.frame_stack, size, size)
    obs, next_obs = (rng.integers(0, 256, shape, dtype=np.uint8) for _ in range(2))
    not_done = np.ones(b)
    not_done[1] = 0.0  # one terminal transition
    batch = {
        "obs": obs,
        "next_obs": next_obs,
        "action": rng.uniform(-1.0, 1.0, (b, action_dim)),
        "reward": rng.normal(size=b),
        "discount": not_done,
    }
    gen = torch.Generator().manual_seed(seed)
    o, n = (torch.as_tensor(x[:, 0], dtype=torch.float64) for x in (obs, next_obs))
    if algo == "drq":
        pad = (cfg.pad,) * 4
        obs_views = [window(F.pad(o, pad, mode="replicate"), size, gen) for _ in range(cfg.q_augs)]
        next_views = [
            window(F.pad(n, pad, mode="replicate"), size, gen) for _ in range(cfg.target_augs)
        ]
    else:
        obs_views, next_views = [window(o, cfg.image_size, gen)], [window(n, cfg.image_size, gen)]
    noise = [
        torch.randn(b, action_dim, generator=gen, dtype=torch.float64)
        for _ in range(len(next_views) + 1)
    ]
    return Inputs(batch, obs_views, next_views, noise)


def are_windows(out: torch.Tensor, src: torch.Tensor) -> bool:
    """Whether each image of out (n, C, s, s) is some s x s window of the same image of src."""
    s = out.shape[-1]
    h, w = src.shape[-2:]
    out, src = out.double(), src.double()
    return all(
        any(
            torch.equal(o, x[:, r : r + s, c : c + s])
            for r in range(h - s + 1)
            for c in range(w - s + 1)
        )
        for o, x in zip(out, src)
    )


def check_augmentations(
    algo: str, cfg: Any, module: types.ModuleType | None, inputs: Inputs
) -> list[str]:
    """Raises unless our augmentation (and RAD's reference crop) returns windows of the
    (replicate-padded) input; returns what was checked."""
    obs = torch.as_tensor(inputs.batch["obs"][:, 0])
    if algo == "drq":
        padded = F.pad(obs.double(), (cfg.pad,) * 4, mode="replicate")
        checks = {"our random_shift": (algorithms.drq.random_shift(obs, cfg.pad), padded)}
    else:
        checks = {"our random_crop": (algorithms.rad.random_crop(obs, cfg.image_size), obs)}
        if module is not None:
            crops = module.rad.random_crop(inputs.batch["obs"][:, 0], cfg.image_size)
            checks["the reference's data_augs.random_crop"] = (torch.as_tensor(crops), obs)
    for what, (out, src) in checks.items():
        if not are_windows(out, src):
            raise RuntimeError(f"{what} returned an image that is no window of its input")
    return [f"{what} returns windows of its input" for what in checks]


class Supply:
    """Prepared tensors handed out in order in place of random draws; each call can be checked
    against the input it should receive."""

    def __init__(
        self, what: str, outputs: list[torch.Tensor], inputs: list[torch.Tensor] | None = None
    ) -> None:
        self.what, self.outputs, self.inputs, self.taken = what, outputs, inputs, 0

    def take(
        self, shape: tuple[int, ...] | None = None, source: torch.Tensor | None = None
    ) -> torch.Tensor:
        i = self.taken
        if i == len(self.outputs):
            raise RuntimeError(f"{self.what}: more draws than the {len(self.outputs)} prepared")
        out = self.outputs[i]
        if shape is not None and tuple(shape) != tuple(out.shape):
            raise RuntimeError(
                f"{self.what} {i}: shape {tuple(shape)}, prepared {tuple(out.shape)}"
            )
        if self.inputs is not None and not torch.equal(source, self.inputs[i]):
            raise RuntimeError(f"{self.what} {i}: applied to another tensor than prepared for")
        self.taken += 1
        return out.clone()

    def check_used(self) -> None:
        if self.taken != len(self.outputs):
            raise RuntimeError(f"{self.what}: {self.taken} of {len(self.outputs)} draws used")


@contextlib.contextmanager
def supplied_noise(noise: Supply) -> Iterator[None]:
    """torch.randn_like (ours, RAD's actor) and torch.distributions' _standard_normal (DrQ's
    SquashedNormal.rsample) return the prepared draws."""

    def randn_like(t: torch.Tensor, **_: object) -> torch.Tensor:
        return noise.take(shape=t.shape)

    def standard_normal(shape: tuple[int, ...], dtype: object, device: object) -> torch.Tensor:
        return noise.take(shape=shape)

    with (
        mock.patch.object(torch, "randn_like", randn_like),
        mock.patch.object(torch.distributions.normal, "_standard_normal", standard_normal),
    ):
        yield
    noise.check_used()


@contextlib.contextmanager
def recorded_steps(
    optimizers: Mapping[str, torch.optim.Optimizer], name_of: Mapping[int, str]
) -> Iterator[Grads]:
    """Each optimizer's step records the gradients it would apply (zeros where a parameter has
    none) under the loss's name, and leaves the parameters alone."""
    grads: Grads = {}

    def recorder(loss: str, opt: torch.optim.Optimizer) -> Callable[..., None]:
        def step(closure: object = None) -> None:
            grads[loss] = {
                name_of[id(p)]: torch.zeros_like(p) if p.grad is None else p.grad.detach().clone()
                for group in opt.param_groups
                for p in group["params"]
            }

        return step

    with contextlib.ExitStack() as stack:
        for loss, opt in optimizers.items():
            stack.enter_context(mock.patch.object(opt, "step", recorder(loss, opt)))
        yield grads


@dataclass(frozen=True)
class Outcome:
    features: dict[str, torch.Tensor]
    """Critic, actor and target encoder outputs on the first obs view, before the update."""
    losses: dict[str, float]
    """critic, actor, alpha."""
    grads: Grads
    params: dict[str, torch.Tensor]
    """After the update, by our names."""


def run_ours(algo: str, agent: Agent, inputs: Inputs) -> Outcome:
    nets, cfg = agent.nets, agent.cfg
    obs, next_obs = (torch.as_tensor(inputs.batch[k][:, 0]) for k in ("obs", "next_obs"))
    views = Supply(
        "our augmentation",
        [*inputs.obs_views, *inputs.next_views],
        [obs] * len(inputs.obs_views) + [next_obs] * len(inputs.next_views),
    )

    def shift(x: torch.Tensor, pad: int, generator: object = None) -> torch.Tensor:
        if pad != cfg.pad:
            raise RuntimeError(f"random_shift called with pad {pad}, config {cfg.pad}")
        return views.take(source=x)

    def crop(x: torch.Tensor, size: int, generator: object = None) -> torch.Tensor:
        if size != cfg.image_size:
            raise RuntimeError(f"random_crop called with size {size}, config {cfg.image_size}")
        return views.take(source=x)

    augment = (
        mock.patch.object(algorithms.drq, "random_shift", shift)
        if algo == "drq"
        else mock.patch.object(algorithms.rad, "random_crop", crop)
    )
    # The agent asks for the batch staged on its device (the CPU here): the arrays as tensors.
    staged = {key: torch.as_tensor(value) for key, value in inputs.batch.items()}
    replay = types.SimpleNamespace(sample_transitions=lambda n, device=None: staged)
    name_of = {id(p): n for n, p in nets.named_parameters()}
    with mock.patch.object(ConvTrunk, "forward", _trunk_forward):
        with torch.no_grad():
            x = inputs.obs_views[0]
            features = {
                "critic": nets.critic_features(x),
                "actor": nets.actor_features(x),
                "target": nets.target_features(x),
            }
        noise = Supply("our policy noise", inputs.noise)
        with recorded_steps(agent.optimizers, name_of) as grads, supplied_noise(noise), augment:
            metrics = agent.update(replay, STEP)
    views.check_used()
    losses = {k: metrics[f"{k}_loss"] for k in ("critic", "actor", "alpha")}
    params = {n: p.detach().clone() for n, p in nets.named_parameters()}
    return Outcome(features, losses, grads, params)


class RecordingLogger:
    """The reference's logger: keeps the scalars, ignores histograms, images and parameters."""

    def __init__(self) -> None:
        self.scalars: dict[str, float] = {}

    def log(self, key: str, value: object, step: int) -> None:
        self.scalars[key] = float(value.detach() if isinstance(value, torch.Tensor) else value)

    def log_histogram(self, *args: object) -> None:
        pass

    log_image = log_param = log_histogram


def run_reference(algo: str, agent: Any, inputs: Inputs, names: Mapping[str, str]) -> Outcome:
    params = reference_params(agent)
    name_of = names_by_id(params, names)
    # RAD's replay hands out obs / 255 (utils.py ReplayBuffer.sample_rad); DrQ's raw floats.
    scale = 1.0 if algo == "drq" else 1.0 / 255.0
    obs = [v * scale for v in inputs.obs_views]
    next_obs = [v * scale for v in inputs.next_views]
    action = torch.as_tensor(inputs.batch["action"])
    reward = torch.as_tensor(inputs.batch["reward"])[:, None]
    not_done = torch.as_tensor(inputs.batch["discount"])[:, None]
    if algo == "drq":
        sample = (obs[0], action, reward, next_obs[0], not_done, obs[1], next_obs[1])
        replay = types.SimpleNamespace(sample=lambda n: sample)
    else:

        def sample_rad(aug_funcs: dict[str, Callable]) -> tuple[torch.Tensor, ...]:
            if list(aug_funcs) != ["crop"]:
                raise RuntimeError(f"reference augmentations {list(aug_funcs)}, expected crop")
            return obs[0], action, reward, next_obs[0], not_done

        replay = types.SimpleNamespace(sample_rad=sample_rad)
    with torch.no_grad():
        features = {
            "critic": agent.critic.encoder(obs[0]),
            "actor": agent.actor.encoder(obs[0]),
            "target": agent.critic_target.encoder(obs[0]),
        }
    optimizers = {
        "critic": agent.critic_optimizer,
        "actor": agent.actor_optimizer,
        "alpha": agent.log_alpha_optimizer,
    }
    logger = RecordingLogger()
    noise = Supply("the reference's policy noise", inputs.noise)
    with recorded_steps(optimizers, name_of) as grads, supplied_noise(noise):
        agent.update(replay, logger, STEP)
    keys = {"critic": "train_critic/loss", "actor": "train_actor/loss", "alpha": "train_alpha/loss"}
    losses = {k: logger.scalars[key] for k, key in keys.items()}
    after = {names[n]: p.detach().clone() for n, p in params.items()}
    return Outcome(features, losses, grads, after)


# --- comparing ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Row:
    quantity: str
    ours: float
    """The value, or a tensor's norm."""
    reference: float
    rel: float
    max_abs: float | None = None
    """Tensors only: the largest elementwise |ours - reference|."""


def scalar_row(quantity: str, ours: float, reference: float) -> Row:
    return Row(quantity, ours, reference, abs(ours - reference) / max(abs(reference), TINY))


def tensor_row(quantity: str, ours: torch.Tensor, reference: torch.Tensor) -> Row:
    diff = (ours - reference).flatten()
    norm = reference.norm().item()
    return Row(
        quantity,
        ours.norm().item(),
        norm,
        diff.norm().item() / max(norm, TINY),
        diff.abs().max().item(),
    )


def _flat(
    values: Mapping[str, torch.Tensor], other: Mapping[str, torch.Tensor], names: list[str]
) -> torch.Tensor:
    """values[n] for the names, flattened and joined; zeros where values lacks n."""
    return torch.cat(
        [(values[n] if n in values else torch.zeros_like(other[n])).flatten() for n in names]
    )


def compare(ours: Outcome, ref: Outcome) -> list[Row]:
    """Rows for the encoder outputs, the losses, each loss's gradients per parameter group (the
    parameters its optimizer holds on either side) and the targets after the update."""
    rows = [tensor_row(f"{k} encoder output", v, ref.features[k]) for k, v in ours.features.items()]
    rows += [scalar_row(f"{k} loss", v, ref.losses[k]) for k, v in ours.losses.items()]
    for loss in ours.losses:
        o, r = ours.grads[loss], ref.grads[loss]
        for group in GROUPS:
            names = sorted(n for n in {*o, *r} if group_of(n) == group)
            if names:
                rows.append(
                    tensor_row(f"{loss} loss grad: {group}", _flat(o, r, names), _flat(r, o, names))
                )
    for group in ("target encoder", "target critic"):
        names = sorted(n for n in ours.params if group_of(n) == group)
        rows.append(
            tensor_row(
                f"{group} after the update",
                _flat(ours.params, {}, names),
                _flat(ref.params, {}, names),
            )
        )
    return rows


def construction_rows(algo: str, agent: Agent, ref: Any) -> list[Row]:
    """Settings and initialization of the two agents as built, before any copying."""
    cfg, nets = agent.cfg, agent.nets
    if algo == "drq":
        every = (ref.actor_update_frequency, ref.critic_target_update_frequency)
        bounds = tuple(ref.actor.log_std_bounds)
    else:
        every = (ref.actor_update_freq, ref.critic_target_update_freq)
        bounds = (ref.actor.log_std_min, ref.actor.log_std_max)
    pairs = [
        ("discount", cfg.discount, ref.discount),
        ("critic tau", cfg.critic_tau, ref.critic_tau),
        ("actor update every", cfg.actor_update_every, every[0]),
        ("target update every", cfg.target_update_every, every[1]),
        ("target entropy", nets.target_entropy, ref.target_entropy),
        ("log std min", nets.actor.log_std_bounds[0], bounds[0]),
        ("log std max", nets.actor.log_std_bounds[1], bounds[1]),
        # ours is a float32 parameter, the reference's a float64 tensor: compared as float32
        ("initial log alpha (float32)", nets.log_alpha.item(), ref.log_alpha.float().item()),
        (
            "conv init: off-centre taps not 0",
            off_centre_nonzeros(nets.trunk),
            off_centre_nonzeros(ref.critic.encoder),
        ),
    ]
    if algo == "rad":
        pairs.append(("encoder tau", cfg.encoder_tau, ref.encoder_tau))
    optimizers = (
        ("critic", agent.critic_opt, ref.critic_optimizer),
        ("actor", agent.actor_opt, ref.actor_optimizer),
        ("alpha", agent.alpha_opt, ref.log_alpha_optimizer),
    )
    for name, opt, ref_opt in optimizers:
        (group,), (ref_group,) = opt.param_groups, ref_opt.param_groups
        for key in ("lr", "eps", "weight_decay"):
            pairs.append((f"{name} Adam {key}", group[key], ref_group[key]))
        for i in (0, 1):
            pairs.append((f"{name} Adam beta{i + 1}", group["betas"][i], ref_group["betas"][i]))
    return [scalar_row(q, float(a), float(b)) for q, a, b in pairs]


# --- known differences -------------------------------------------------------------------------


def _exact_squash(
    mu: torch.Tensor, pi: torch.Tensor, log_pi: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """curl_sac.squash with the exact tanh log-determinant, 2 (log 2 - u - softplus(-2u))."""
    log_det = 2.0 * (math.log(2.0) - pi - F.softplus(-2.0 * pi))
    return torch.tanh(mu), torch.tanh(pi), log_pi - log_det.sum(-1, keepdim=True)


def aligned(algo: str, module: types.ModuleType, cfg: Any) -> contextlib.AbstractContextManager:
    """The reference with its known update differences from ours neutralized."""
    if algo == "drq":
        m = cfg.q_augs
        mse = types.SimpleNamespace(mse_loss=lambda a, b: F.mse_loss(a, b) / m)
        return mock.patch.object(module, "F", mse)
    return mock.patch.object(module, "squash", _exact_squash)


KNOWN_SETTINGS = {"drq": ("conv init: off-centre taps not 0",)}
"""Settings rows whose difference is known and recorded in docs/validation.md: drq.py's
utils.weight_init is orthogonal over the whole 3x3 kernel, ours the delta-orthogonal init of
SAC-AE/RAD (initial weights only; an update from copied weights is unaffected)."""

ALIGNED = {
    "drq": "drq.py's F.mse_loss divided by M = 2, so its critic loss averages the M shifts",
    "rad": "curl_sac.squash with the exact tanh log-det (_exact_squash) in place of its own",
}
DETAILS = {
    "drq": (
        "CHANGES NUMBERS: critic loss over the M = 2 shifts. The reference sums the M terms "
        "(drq.py DRQAgent.update_critic: critic_loss += ...); ours averages them "
        "(algorithms/drq.py DrQAgent.update_critic, the paper's Eq. 4). Our critic loss and its "
        "gradients are 1/M of the reference's; Adam's first-moment/RMS ratio is scale-free, so "
        "the step differs only through Adam's eps = 1e-8.",
        "CHANGES INIT ONLY: conv init. The reference's utils.weight_init applies orthogonal_ to "
        "the whole 3x3 kernel; ours (algorithms/common/encoder.py weight_init) is the "
        "delta-orthogonal init of SAC-AE/RAD (centre tap only). Weights are copied here, so no "
        "number of the update changes; a run from scratch starts from other weights.",
        "NO CHANGE: the reference's actor optimizer holds the actor's whole encoder, convs "
        "tied to the critic's included (DRQAgent.__init__: Adam(self.actor.parameters())); "
        "their gradient is None under the detached actor loss and Adam skips them. Ours holds "
        "the actor head and policy (pixel_sac.py PixelSACNets.actor_parameters).",
        "NO CHANGE: the reference's actor loss runs the critic with gradients "
        "(update_actor_and_alpha: self.critic(obs, action, detach_encoder=True)); its head and "
        "Q nets get gradients no optimizer applies (critic_optimizer.zero_grad() clears them). "
        "Ours takes the critic head under no_grad and freezes the Q nets (pixel_sac.py).",
        "NEGLIGIBLE: log_alpha is a float64 tensor in the reference (np.log), a float32 "
        "parameter in ours: alpha differs by float32 rounding (1e-8 relative) in float32 "
        "training; both are float64 here.",
        "SAME (rows 'target encoder output', 'critic loss' aligned): the critic target "
        "averages K = 2 shifts of next_obs, each through the online actor and the target "
        "encoder and Q nets (drq.py: critic_target has its own encoder).",
        "SAME ('actor loss grad: encoder' 0 on both): the actor reads the first shift of obs "
        "through a stop-gradient on the convs (detach_encoder=True; ours actor_features).",
        "SAME ('... encoder output'): the encoder output is LayerNorm, then tanh "
        "(Encoder.output_logits = False; ours Head with tanh).",
        "SAME ('actor loss', 'alpha loss'): log_std tanh-squashed into [-10, 2]; the tanh "
        "log-det 2 (log 2 - u - softplus(-2u)) (utils.TanhTransform) as ours.",
        "SAME ('target ... after the update'): the whole critic side, encoder included, "
        "soft-updated with critic_tau = 0.01.",
        "NOT RUN: the reference's shift (replay_buffer.py: ReplicationPad2d(4), then kornia "
        "RandomCrop(84)); ours checked to return windows of the replicate-padded input.",
    ),
    "rad": (
        "CHANGES NUMBERS: tanh correction of log pi. The reference subtracts "
        "log(relu(1 - tanh(u)^2) + 1e-6) (curl_sac.py squash); ours the exact "
        "2 (log 2 - u - softplus(-2u)) (algorithms/common/sac.py squashed_gaussian_sample). "
        "The 1e-6 lowers log pi by about 1e-6 cosh(u)^2 per action dimension and caps the "
        "correction at -log(1e-6) = 13.8 (from |u| of about 7.6): in the critic target, the "
        "actor loss and the alpha loss.",
        "NO CHANGE: the reference's actor optimizer holds the actor's whole encoder, convs "
        "tied to the critic's included (RadSacAgent.__init__: Adam(self.actor.parameters())); "
        "their gradient is None under the detached actor loss and Adam skips them. Ours holds "
        "the actor head and policy (pixel_sac.py PixelSACNets.actor_parameters).",
        "NO CHANGE: the reference's actor loss runs the critic with gradients "
        "(update_actor_and_alpha: self.critic(obs, pi, detach_encoder=True)); its head and Q "
        "nets get gradients no optimizer applies. Ours takes the critic head under no_grad.",
        "NO CHANGE HERE: the reference's encoder divides by 255 only if obs.max() > 1 "
        "(encoder.py PixelEncoder.forward_conv); its replay already divides (utils.py "
        "sample_rad), acting passes raw frames. Ours always divides (ConvTrunk.forward).",
        "NO CHANGE: RadSacAgent also builds CURL.W, an encoder and a CPC optimizer, all unused "
        "by its update (update_cpc is commented out); they are not mapped.",
        "METRIC ONLY: the reference logs the Gaussian's entropy from log_std "
        "(update_actor_and_alpha), ours -mean log pi (pixel_sac.py).",
        "NEGLIGIBLE: log_alpha is a float64 tensor in the reference (np.log), a float32 "
        "parameter in ours (1e-8 relative in float32 training); both are float64 here.",
        "SAME ('... encoder output'): the encoder output is the LayerNorm output, no tanh "
        "(make_encoder(..., output_logits=True); ours encoder_tanh = False).",
        "SAME ('target ... after the update', 'critic loss' aligned): the target takes the "
        "online actor and critic_target (encoder and Q); the Q nets soft-update with critic_tau "
        "= 0.01, the encoder with encoder_tau = 0.05.",
        "SAME ('actor loss grad: encoder' 0 on both): the actor reads detached conv features; "
        "log_std tanh-squashed into [-10, 2].",
        "SAME (checked above): obs and next_obs cropped independently, offsets uniform over "
        "[0, H - h] (data_augs.random_crop; ours random_crop).",
    ),
}


# --- the check ---------------------------------------------------------------------------------


def run_pair(
    algo: str, module: types.ModuleType, cfg: Any, action_dim: int, seed: int, align: bool
) -> tuple[list[Row], list[Row], list[str]]:
    """Builds both agents, runs one update on each: (construction rows, update rows, checks)."""
    agent = our_agent(algo, cfg, action_dim, seed)
    ref = reference_agent(algo, module, cfg, action_dim)
    built = construction_rows(algo, agent, ref)
    inputs = make_inputs(algo, cfg, action_dim, seed)
    checks = check_augmentations(algo, cfg, module, inputs)
    check_trunk_cast(
        agent.nets.trunk, torch.as_tensor(inputs.batch["obs"][:, 0]), inputs.obs_views[0].float()
    )
    checks.append("our ConvTrunk in float32 is bitwise its float64-ready stand-in")
    float64_with_distinct_targets(agent.nets, seed + 1)
    for side in (ref.actor, ref.critic, ref.critic_target):
        side.double()
    ref.log_alpha.data = ref.log_alpha.data.double()
    names = reference_names(algo, cfg.num_layers)
    ref_params = reference_params(ref)
    copy_params(dict(agent.nets.named_parameters()), ref_params, names)
    names_by_id(ref_params, names)
    checks.append(
        f"parameter map: all {len(ref_params)} reference tensors from all "
        f"{len(set(names.values()))} of ours, shapes equal; the reference's actor convs are "
        "its critic's, as ours share one trunk"
    )
    ours = run_ours(algo, agent, inputs)
    with aligned(algo, module, cfg) if align else contextlib.nullcontext():
        theirs = run_reference(algo, ref, inputs, names)
    return built, compare(ours, theirs), checks


def print_table(rows: list[Row]) -> None:
    print("| quantity | ours | reference | rel. diff | max abs diff |")
    print("|---|---|---|---|---|")
    for r in rows:
        max_abs = "" if r.max_abs is None else f"{r.max_abs:.1e}"
        print(f"| {r.quantity} | {r.ours:.10g} | {r.reference:.10g} | {r.rel:.1e} | {max_abs} |")


def check(algo: str, path: Path, action_dim: int, seed: int, tol: float) -> int:
    module, stand_ins = load_reference(algo, path)
    cfg = replace(ALGORITHMS[algo].config(), **SMALL)
    built, updated, checks = run_pair(algo, module, cfg, action_dim, seed, align=False)
    c = 3 * cfg.frame_stack
    size = cfg.render_size if algo == "drq" else cfg.image_size
    print(f"# reference: {path.resolve()} ({REFERENCE[algo][1]}), commit {commit_of(path)}")
    print(f"# stand-in modules: {', '.join(stand_ins) or 'none'}")
    print(
        f"# {algo}: obs {c}x{size}x{size} (rendered {cfg.render_size}), {action_dim} action dims, "
        f"batch {cfg.batch_size}, hidden {cfg.hidden_dim}, features {cfg.feature_dim}, "
        f"{cfg.num_layers} convs x {cfg.num_filters}; float64, torch {torch.__version__}, "
        f"update at step {STEP}, seed {seed}"
    )
    for line in checks:
        print(f"# checked: {line}")
    print()
    rows = built + updated
    print_table(rows)
    print("\nDetails, ours vs the reference (SAME: what the named rows verify):")
    for note in DETAILS[algo]:
        print(f"- {note}")
    bad = [r.quantity for r in rows if r.rel > tol]
    if not bad:
        print(f"\nRESULT: all {len(rows)} rows agree within {tol:g}")
        return 0
    _, realigned, _ = run_pair(algo, module, cfg, action_dim, seed, align=True)
    again = {r.quantity: r for r in realigned}
    print(f"\nAligned run, the reference with {ALIGNED[algo]}; the update rows that differed:")
    print_table([again[q] for q in bad if q in again])
    largest = max(r.rel for r in realigned)
    print(f"largest rel. diff over all {len(realigned)} update rows: {largest:.1e}")
    still = [q for q in bad if q in again and again[q].rel > tol]
    unknown = [q for q in bad if q not in again and q not in KNOWN_SETTINGS.get(algo, ())]
    print(
        f"\nRESULT: {len(bad)} of {len(rows)} rows differ by more than {tol:g}: {', '.join(bad)}. "
        f"Update rows still differing in the aligned run: {', '.join(still) or 'none'}; "
        f"settings rows differing beyond the known ones: {', '.join(unknown) or 'none'}"
    )
    return 1 if still or unknown else 0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument("--algo", choices=sorted(REFERENCE), required=True)
    p.add_argument("--reference", type=Path, required=True, help="checkout of the reference code")
    p.add_argument("--action-dim", type=int, default=6)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tol", type=float, default=1e-9, help="largest relative difference allowed")
    args = p.parse_args()
    torch.set_num_threads(1)
    sys.exit(check(args.algo, args.reference, args.action_dim, args.seed, args.tol))


if __name__ == "__main__":
    main()
