"""How an agent's networks compute: number precision, memory format and compilation.

These are settings of a run (`TrainConfig.precision`, `channels_last`, `compile`), not of an
algorithm: the loop applies them with `configure` to every network of an agent once it is
built, the same way for every algorithm, so no agent's update mentions them.

- `precision="bf16"`: each network's forward pass runs under autocast to bfloat16 (its convs,
  transposed convs and matmuls in bf16; the ops autocast keeps in fp32, such as layer norm,
  stay fp32) and hands fp32 back, so every loss, target, log-density, optimizer state and the
  replay stay fp32. Only where the device computes bf16 natively (`bf16_support`): emulated,
  bf16 is slower than fp32.
- `channels_last`: the 4-d weights of every conv stack are stored NHWC, the layout oneDNN's
  and cuDNN's fastest kernels take; inputs follow the weights.
- `compile`: `torch.compile` of each network's forward (and, through AOTAutograd, its
  backward), compiled at its first call.

A network is a direct child of a module the agent holds (PixelSACNets' trunk, heads, actor and
critics; SMuCo's and SLAC's model parts, actor and critics), or the held module itself when it
has no children.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

PRECISIONS = ("fp32", "bf16")


def networks(agent: object) -> list[nn.Module]:
    """The networks of `agent`, each once, in attribute order."""
    found: dict[int, nn.Module] = {}
    for value in vars(agent).values():
        if not isinstance(value, nn.Module):
            continue
        children = [child for child in _expand(value) if any(True for _ in child.parameters())]
        for child in children or [value]:
            found.setdefault(id(child), child)
    return list(found.values())


def _expand(module: nn.Module) -> list[nn.Module]:
    """A module's children, ModuleLists and ModuleDicts opened to their members."""
    out: list[nn.Module] = []
    for child in module.children():
        if isinstance(child, (nn.ModuleList, nn.ModuleDict)):
            out.extend(_expand(child))
        else:
            out.append(child)
    return out


def bf16_support(device: torch.device) -> str | None:
    """None where `device` computes bf16 natively; else why not, in a few words."""
    if device.type == "cuda":
        return None if torch.cuda.is_bf16_supported() else "this GPU has no bf16 support"
    if device.type == "cpu":
        cpu = torch.cpu
        if cpu._is_avx512_bf16_supported() or cpu._is_amx_tile_supported():
            return None
        return (
            f"this CPU ({torch.backends.cpu.get_cpu_capability()}) has neither AVX-512 BF16 "
            "nor AMX, so bf16 would be emulated and slower than fp32"
        )
    return f"bf16 is not supported on {device.type}"


def check_precision(precision: str, device: torch.device) -> None:
    """Raises ValueError, in one line, for a precision the device cannot run fast."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision={precision!r}; valid: {', '.join(PRECISIONS)}")
    if precision == "bf16":
        reason = bf16_support(device)
        if reason:
            raise ValueError(f"precision=bf16 on {device.type}: {reason}; valid here: fp32")


class _Autocast:
    """Forward hooks that run a module under autocast and return its outputs as fp32."""

    def __init__(self, device_type: str, dtype: torch.dtype) -> None:
        self.device_type, self.dtype = device_type, dtype
        self.active: list[torch.autocast] = []

    def enter(self, module: nn.Module, args: tuple) -> None:
        ctx = torch.autocast(self.device_type, dtype=self.dtype)
        ctx.__enter__()
        self.active.append(ctx)

    def leave(self, module: nn.Module, args: tuple, output):
        self.active.pop().__exit__(None, None, None)
        return _to_float(output)


def _to_float(out):
    """A network's output with its floating tensors as fp32: tensors, tuples (named ones
    too), lists, dicts and dataclasses of them (SMuCo's and PI-SAC's Gaussians)."""
    if isinstance(out, torch.Tensor):
        return out.float() if out.is_floating_point() else out
    if isinstance(out, tuple):
        items = [_to_float(o) for o in out]
        return type(out)(*items) if hasattr(out, "_fields") else tuple(items)
    if isinstance(out, list):
        return [_to_float(o) for o in out]
    if isinstance(out, dict):
        return {k: _to_float(v) for k, v in out.items()}
    if dataclasses.is_dataclass(out) and not isinstance(out, type):
        fields = {f.name: _to_float(getattr(out, f.name)) for f in dataclasses.fields(out)}
        return dataclasses.replace(out, **fields)
    return out


def autocast_networks(nets: list[nn.Module], device_type: str) -> None:
    """Runs each network's forward under autocast to bf16 and hands fp32 back (unchecked:
    `configure` checks the device first)."""
    hooks = _Autocast(device_type, torch.bfloat16)
    for net in nets:
        net.register_forward_pre_hook(hooks.enter)
        net.register_forward_hook(hooks.leave)


SETTINGS = ("precision", "channels_last", "compile")
"""The `TrainConfig` fields that `configure` applies."""


def run_settings(train: object) -> dict:
    """`configure`'s keyword arguments from a run's `TrainConfig`."""
    return {name: getattr(train, name) for name in SETTINGS}


def configure(
    agent: object,
    device: torch.device,
    *,
    precision: str = "fp32",
    channels_last: bool = False,
    compile: bool = False,
) -> list[nn.Module]:
    """Applies the settings to the agent's networks, in place; returns the networks. Call it
    before loading a checkpoint into the agent (loading copies values into the weights, in
    whatever layout they have)."""
    check_precision(precision, device)
    nets = networks(agent)
    if channels_last:
        for value in vars(agent).values():
            if isinstance(value, nn.Module):
                value.to(memory_format=torch.channels_last)
    if precision == "bf16":
        autocast_networks(nets, device.type)
    if compile:
        for net in nets:
            net.compile()
    return nets
