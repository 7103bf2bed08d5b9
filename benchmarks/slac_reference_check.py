"""SLAC's latent model beside the PyTorch port's, one loss and its gradients on the same batch.

python benchmarks/slac_reference_check.py --reference PATH [--preset paper] [--batch 4]
    [--dtype float64|float32] [--action-dim 1] [--seed 0] [--tol T] [--aligned-tol T] [--no-jit]

PATH is a checkout of toshikwa/slac.pytorch (algorithms/slac/model.py follows commit 8b9d520);
nothing of it is copied here. The script imports `slac/network/latent.py` (LatentModel, a
torch.jit.ScriptModule; it needs torch and numpy only, the port's trainer is never imported)
from PATH at run time. It runs the port's TorchScript as written; with `--no-jit`, or when
building the scripted port fails, the script runs itself again with PYTORCH_JIT=0 (torch reads
it at import, so it cannot be switched in-process) and the port's modules run as plain Python.

It builds our `algorithms.slac.model.LatentModel` with the preset's sizes (harness.config's
`resolve("slac", "dmc/cartpole-swingup", 0, preset)`: depth, z1_dim, z2_dim, latent_hidden,
decoder_std; 3 channels, --action-dim) and the port's with the same (feature_dim = 8 x depth,
hidden_units = (latent_hidden,) * 2). The port's Encoder and Decoder are hard-wired to depth 32
(32/64/128/256 channels) and its decoder std to sqrt(0.1), so only presets with those (`paper`)
can be compared; another stops with a one-line error. Then it
  - checks the layers match one by one (kind, channels, kernel, stride, padding, output
    padding, leaky-ReLU slope);
  - copies our weights into the port by name (encoder.net -> compressor.net, decoder.net ->
    decoder.net, z2_prior_init = z2_posterior_init -> z2_first, z2_prior = z2_posterior ->
    z2_next, z1_posterior_init -> z1_first_posterior; z1_prior, z1_posterior, reward keep
    their names): every port parameter, the aliases included, gets a value of its shape and
    every one of ours is used, else it stops;
  - draws one batch: images (B, 9, 3, 64, 64) uniform in [0, 1], actions (B, 8, A) in [-1, 1],
    rewards N(0, 1), done all zeros (our replay never yields a reward past an episode's end);
  - runs the filter of both on the same features from the same torch seed: both draw their
    posterior noise with randn_like in the order z1_0, z2_0, z1_1, z2_1, ..., which the
    sample rows confirm;
  - runs both losses from the same seed and compares the terms (ours: terms["kl"],
    -terms["image_log_likelihood"], -terms["reward_log_likelihood"]; the port: loss_kld,
    loss_image, loss_reward), their total and the gradient of the total for every parameter,
    as the largest relative difference max|a - b| / max|b| over each module's parameters.

The one known difference: the port's log-likelihoods divide by (std + 1e-8), ours by std. That
moves each Gaussian term by about 2e-8 / std relative (image std sqrt(0.1): 6e-8; the reward
std, softplus(.) + 1e-5, is about 0.7 at init), so in float64 the rows differ by ~1e-7. Each
row is then computed again with our `gaussian_log_prob` given the port's epsilon (the
"with the port's epsilon" column); with that the two codes run the same operations and should
agree to rounding (the same kernels: in practice bitwise). Exit 0 when every row is within
--tol as is (float64 default 1e-6: the epsilon's ~1e-7 with a margin, where a real difference
moves rows by 1e-4 or more: posterior noise from another seed moves the samples and gradients
by ~1, a decoder bias off by 1e-3 of its layer's weights the total by 2e-4 and the gradients
by 1e-2) and within --aligned-tol with the epsilon (float64 default 1e-10, room for
summation order only). In float32, 1e-8 is below the float32 spacing of both stds, std + 1e-8 == std,
and both tolerances default to 1e-5 (float32 rounding of a 110k-pixel sum). Exit 1 otherwise
or when the layers differ, 2 on usage errors (no port at PATH, an unmatched preset).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import math
import os
import subprocess
import sys
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from unittest import mock

import torch
from torch import nn

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import algorithms.slac.model as slac_model  # noqa: E402
from algorithms.slac.model import LatentModel  # noqa: E402

TASK = "dmc/cartpole-swingup"
CHANNELS, FRAMES = 3, 9  # the port's state_shape[0], T + 1 frames of 64 px
PORT_DEPTH = 32  # the port's Encoder/Decoder channel counts: 32, 64, 128, 256
PORT_DECODER_STD = math.sqrt(0.1)  # the port's LatentModel passes std=np.sqrt(0.1)
PORT_EPS = 1e-8  # the port's log-likelihoods divide by (std + 1e-8)

# port module -> ours; the other port modules keep their names.
PREFIXES = {
    "encoder.": "compressor.",
    "z2_prior_init.": "z2_first.",
    "z2_posterior_init.": "z2_first.",
    "z2_prior.": "z2_next.",
    "z2_posterior.": "z2_next.",
    "z1_posterior_init.": "z1_first_posterior.",
}
GROUPS = (
    "compressor",
    "z1_first_posterior",
    "z2_first",
    "z1_posterior",
    "z1_prior",
    "z2_next",
    "reward",
    "decoder",
)


def ours_name(port_name: str) -> str:
    """The name of our parameter a port parameter receives."""
    for src, dst in PREFIXES.items():
        if port_name.startswith(src):
            return dst + port_name[len(src) :]
    return port_name


def copy_params(
    ours: Mapping[str, torch.Tensor], port: Mapping[str, torch.Tensor], name_of=ours_name
) -> None:
    """port[n] <- ours[name_of(n)] for every n; stops unless every port parameter gets a value
    of its shape and every one of ours is used."""
    errors, used = [], set()
    for name, p in port.items():
        src = name_of(name)
        if src not in ours:
            errors.append(f"{name} <- {src}: no such parameter of ours")
        elif ours[src].shape != p.shape:
            errors.append(f"{name} {tuple(p.shape)} <- {src} {tuple(ours[src].shape)}")
        used.add(src)
    errors += [f"{n} is mapped to nothing" for n in ours if n not in used]
    if errors:
        raise ValueError("parameter map: " + "; ".join(errors))
    with torch.no_grad():
        for name, p in port.items():
            p.copy_(ours[name_of(name)])


def layers(net: nn.Module) -> list[tuple]:
    """Each layer of a Sequential as the attributes that decide its numbers."""
    keys = ("in_channels", "out_channels", "kernel_size", "stride", "padding")
    keys += ("output_padding", "dilation", "groups", "in_features", "out_features")
    keys += ("negative_slope",)
    return [
        (m._get_name(), *((k, getattr(m, k)) for k in keys if hasattr(m, k)))
        for m in net
        if not isinstance(m, nn.Flatten)  # ours flattens in the net, the port with a view
    ]


def architecture_diffs(ours: LatentModel, port: nn.Module) -> list[str]:
    pairs = [("encoder.net", ours.compressor.net), ("decoder.net", ours.decoder.net)]
    pairs += [(f"{p}.net", getattr(ours, ours_name(p + ".")[:-1]).net) for p in (
        "z2_prior_init", "z1_prior", "z2_prior", "z1_posterior_init", "z1_posterior", "reward"
    )]  # fmt: skip
    diffs = []
    for port_name, net in pairs:
        a, b = layers(net), layers(port.get_submodule(port_name))
        if len(a) != len(b):
            diffs.append(f"{port_name}: {len(a)} layers here, {len(b)} in the port")
        for i, (x, y) in enumerate(zip(a, b)):
            if x != y:
                diffs.append(f"{port_name}[{i}]: ours {x}, port {y}")
    return diffs


@dataclass
class Batch:
    images: torch.Tensor  # (B, T + 1, C, 64, 64) in [0, 1]
    actions: torch.Tensor  # (B, T, A) in [-1, 1]
    rewards: torch.Tensor  # (B, T)
    done: torch.Tensor  # (B, T), zeros


def make_batch(batch: int, action_dim: int, dtype: torch.dtype, seed: int) -> Batch:
    gen = torch.Generator().manual_seed(seed)
    t = FRAMES - 1
    return Batch(
        torch.rand(batch, FRAMES, CHANNELS, 64, 64, generator=gen, dtype=dtype),
        torch.rand(batch, t, action_dim, generator=gen, dtype=dtype) * 2 - 1,
        torch.randn(batch, t, generator=gen, dtype=dtype),
        torch.zeros(batch, t, dtype=dtype),
    )


@dataclass
class Outcome:
    values: dict[str, torch.Tensor]  # quantity -> tensor
    grads: dict[str, torch.Tensor]  # our parameter name -> gradient of the total


def _grads(total: torch.Tensor, params: Mapping[str, torch.Tensor], name_of) -> dict:
    names = list(params)
    gs = torch.autograd.grad(total, [params[n] for n in names])
    return {name_of(n): g for n, g in zip(names, gs, strict=True)}


def run_ours(model: LatentModel, b: Batch, noise_seed: int) -> Outcome:
    with torch.no_grad():
        torch.manual_seed(noise_seed)
        post = model.posterior(model.compressor(b.images), b.actions)
    torch.manual_seed(noise_seed)
    total, terms = model.loss(b.images, b.actions, b.rewards)
    values = {
        "posterior z1 means": post.z1_mean,
        "posterior z1 samples": post.z1,
        "posterior z2 samples": post.z2,
        "KL term": terms["kl"],
        "image term (-log p(x|z))": -terms["image_log_likelihood"],
        "reward term (-log p(r|z,a,z'))": -terms["reward_log_likelihood"],
        "total loss": total,
    }
    return Outcome(values, _grads(total, dict(model.named_parameters()), lambda n: n))


def run_port(port: nn.Module, b: Batch, noise_seed: int) -> Outcome:
    with torch.no_grad():
        torch.manual_seed(noise_seed)
        z1_mean, _, z1, z2 = port.sample_posterior(port.encoder(b.images), b.actions)
    torch.manual_seed(noise_seed)
    kld, image, reward = port.calculate_loss(
        b.images, b.actions, b.rewards[..., None], b.done[..., None]
    )
    total = kld + image + reward
    values = {
        "posterior z1 means": z1_mean,
        "posterior z1 samples": z1,
        "posterior z2 samples": z2,
        "KL term": kld,
        "image term (-log p(x|z))": image,
        "reward term (-log p(r|z,a,z'))": reward,
        "total loss": total,
    }
    return Outcome(values, _grads(total, dict(port.named_parameters()), ours_name))


def eps_log_prob(eps: float):
    """Our gaussian_log_prob with the port's (std + eps) in the noise."""

    def log_prob(x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
        return -0.5 * ((x - mean) / (std + eps)).pow(2) - std.log() - 0.5 * math.log(2 * math.pi)

    return log_prob


@contextlib.contextmanager
def port_epsilon(eps: float = PORT_EPS) -> Iterator[None]:
    """Our model's log-likelihoods with the port's epsilon, for the call."""
    with mock.patch.object(slac_model, "gaussian_log_prob", eps_log_prob(eps)):
        yield


def rel(a: torch.Tensor, b: torch.Tensor) -> float:
    a, b = a.detach().double(), b.detach().double()
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-12))


@dataclass
class Row:
    quantity: str
    ours: float | None
    port: float | None
    rel: float
    aligned: float


def compare(ours: Outcome, port: Outcome, aligned: Outcome) -> list[Row]:
    """One row per value (ours and the port's shown for scalars) and one per module group of
    gradients (the largest relative difference over its parameters)."""
    rows = []
    for q, ref in port.values.items():
        scalar = ref.numel() == 1
        rows.append(
            Row(
                q,
                float(ours.values[q].detach()) if scalar else None,
                float(ref.detach()) if scalar else None,
                rel(ours.values[q], ref),
                rel(aligned.values[q], ref),
            )
        )
    if set(ours.grads) != set(port.grads):
        raise ValueError(f"gradients of different parameters: {set(ours.grads) ^ set(port.grads)}")
    for group in GROUPS:
        names = [n for n in port.grads if n.split(".")[0] == group]
        if not names:
            raise ValueError(f"no parameters in group {group}")
        rows.append(
            Row(
                f"d total / d {group} ({len(names)} tensors)",
                None,
                None,
                max(rel(ours.grads[n], port.grads[n]) for n in names),
                max(rel(aligned.grads[n], port.grads[n]) for n in names),
            )
        )
    return rows


def commit_of(path: Path) -> str:
    """PATH's git commit, if PATH is the top of a git checkout (not a folder inside another)."""

    def git(*args: str) -> str:
        try:
            done = subprocess.run(["git", "-C", str(path), *args], capture_output=True, text=True)
        except OSError:
            return ""
        return done.stdout.strip() if done.returncode == 0 else ""

    top = git("rev-parse", "--show-toplevel")
    if not top or Path(top).resolve() != path.resolve():
        return "unknown (not a git checkout)"
    return git("rev-parse", "HEAD") or "unknown"


FALLBACK = "SLAC_REFERENCE_CHECK_JIT_FALLBACK"  # why this process was started without TorchScript


def jit_enabled() -> bool:
    state = getattr(getattr(torch.jit, "_state", None), "_enabled", None)
    return bool(state.enabled) if state is not None else os.environ.get("PYTORCH_JIT") != "0"


def restart_without_jit(reason: str) -> None:
    """Runs this script again with PYTORCH_JIT=0: torch reads the variable when it is imported
    (torch.jit.ScriptModule is defined by it then), so it cannot be turned off in-process."""
    if os.environ.get(FALLBACK):
        raise RuntimeError(f"PYTORCH_JIT=0 did not turn TorchScript off ({reason})")
    print(f"restarting with PYTORCH_JIT=0: {reason}", flush=True)
    env = dict(os.environ, PYTORCH_JIT="0", **{FALLBACK: reason})
    os.execve(sys.executable, [sys.executable, str(Path(__file__).resolve()), *sys.argv[1:]], env)


def build_port(path: Path, no_jit: bool, **sizes) -> tuple[nn.Module, str]:
    """The port's LatentModel(**sizes), and how it was imported. The port scripts its modules
    when they are built, so a TorchScript failure shows here; the script then runs again
    with TorchScript off."""
    if no_jit and jit_enabled():
        restart_without_jit("--no-jit")
    sys.path.insert(0, str(path))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # torch.jit.script's notice
            port = importlib.import_module("slac.network.latent").LatentModel(**sizes)
    except Exception as e:  # noqa: BLE001 - any scripting failure, retried without TorchScript
        if not jit_enabled():
            raise
        restart_without_jit(f"the scripted port failed: {type(e).__name__}: {str(e).strip()[:200]}")
    if jit_enabled():
        return port, "TorchScript on (torch.jit.ScriptModule as written)"
    return (
        port,
        f"TorchScript off (PYTORCH_JIT=0; {os.environ.get(FALLBACK) or 'set by the caller'})",
    )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reference", type=Path, required=True, help="a toshikwa/slac.pytorch checkout")
    p.add_argument("--preset", default="paper", help="slac preset (the port matches paper only)")
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    p.add_argument("--action-dim", type=int, default=1, help="cartpole-swingup's is 1")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tol", type=float, default=None, help="every row, as is")
    p.add_argument("--aligned-tol", type=float, default=None, help="every row, port's epsilon")
    p.add_argument("--no-jit", action="store_true", help="import the port with TorchScript off")
    args = p.parse_args()
    float64 = args.dtype == "float64"
    tol = args.tol if args.tol is not None else (1e-6 if float64 else 1e-5)
    aligned_tol = args.aligned_tol if args.aligned_tol is not None else (1e-10 if float64 else 1e-5)

    path = args.reference.resolve()
    if not (path / "slac" / "network" / "latent.py").exists():
        print(
            f"--reference {args.reference}: no slac/network/latent.py there (a slac.pytorch checkout?)"
        )
        return 2
    from harness.config import resolve

    cfg = resolve("slac", TASK, 0, args.preset).agent
    if cfg.depth != PORT_DEPTH or not math.isclose(cfg.decoder_std, PORT_DECODER_STD):
        print(
            f"--preset {args.preset}: depth {cfg.depth}, decoder_std {cfg.decoder_std:.4g}; the port's "
            f"Encoder/Decoder are fixed at depth {PORT_DEPTH} and std sqrt(0.1): use --preset paper"
        )
        return 2

    a = args.action_dim
    port, how = build_port(
        path,
        args.no_jit,
        state_shape=(CHANNELS, 64, 64),
        action_shape=(a,),
        feature_dim=8 * cfg.depth,
        z1_dim=cfg.z1_dim,
        z2_dim=cfg.z2_dim,
        hidden_units=(cfg.latent_hidden,) * 2,
    )
    torch.set_num_threads(min(2, torch.get_num_threads()))
    dtype = torch.float64 if float64 else torch.float32
    torch.manual_seed(args.seed)
    ours = LatentModel(
        CHANNELS, a, cfg.depth, cfg.z1_dim, cfg.z2_dim, cfg.latent_hidden, cfg.decoder_std
    )
    ours.to(dtype)
    port.to(dtype)
    diffs = architecture_diffs(ours, port)
    port_params = dict(port.named_parameters(remove_duplicate=False))
    copy_params(dict(ours.named_parameters()), port_params)
    if port.z2_posterior_init is not port.z2_prior_init or port.z2_posterior is not port.z2_prior:
        diffs.append("the port's posterior z2 modules are not its prior's")
    if not math.isclose(float(port.decoder.std), cfg.decoder_std):
        diffs.append(f"decoder std: ours {cfg.decoder_std}, port {port.decoder.std}")

    b = make_batch(args.batch, a, dtype, args.seed)
    noise_seed = args.seed + 1
    ref = run_port(port, b, noise_seed)
    mine = run_ours(ours, b, noise_seed)
    with port_epsilon():
        aligned = run_ours(ours, b, noise_seed)
    rows = compare(mine, ref, aligned)

    print(f"reference: {path} (commit {commit_of(path)}); port imported with {how}")
    print(f"torch {torch.__version__}, {args.dtype}")
    print(
        f"preset {args.preset}: depth {cfg.depth}, z1 {cfg.z1_dim}, z2 {cfg.z2_dim}, hidden "
        f"{cfg.latent_hidden}, decoder std {cfg.decoder_std:.6g}; batch {args.batch}, "
        f"{FRAMES} frames, action dim {a}, seeds {args.seed} (batch) / {noise_seed} (noise)"
    )
    n_unique = len(dict(port.named_parameters()))
    print(
        f"weights: {len(port_params)} port parameters ({n_unique} tensors, z2 prior = posterior) "
        f"<- {len(dict(ours.named_parameters()))} of ours, shapes equal"
    )
    print("layers: " + ("the same, one by one" if not diffs else "DIFFER: " + " | ".join(diffs)))
    print()
    print("| quantity | ours | port | relative difference | with the port's epsilon |")
    print("|---|---:|---:|---:|---:|")
    fmt = lambda v: "" if v is None else f"{v:.10g}"  # noqa: E731
    for r in rows:
        print(f"| {r.quantity} | {fmt(r.ours)} | {fmt(r.port)} | {r.rel:.2e} | {r.aligned:.2e} |")
    worst, worst_aligned = max(r.rel for r in rows), max(r.aligned for r in rows)
    print()
    print(
        f"largest relative difference {worst:.2e} (tolerance {tol:g}); with the port's "
        f"(std + {PORT_EPS:g}) in our log-likelihoods {worst_aligned:.2e} (tolerance {aligned_tol:g})"
    )
    bad = [r.quantity for r in rows if r.rel > tol or r.aligned > aligned_tol]
    ok = not bad and not diffs
    print(
        "RESULT: agree; the remaining difference is the port's epsilon"
        if ok
        else "RESULT: differ: " + ", ".join(bad + (["layers"] if diffs else []))
    )
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
