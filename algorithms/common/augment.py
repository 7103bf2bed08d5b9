"""Batch-time image transforms, on whatever device the batch lives on.

Every function takes images shaped (..., C, H, W) with C = 3 * frame_stack (uint8 or float)
and draws one random transform per image, shared by all frames of its stack.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def _flat(x: torch.Tensor) -> tuple[torch.Tensor, tuple[int, ...]]:
    lead = x.shape[:-3]
    return x.reshape(-1, *x.shape[-3:]), lead


def random_crop(
    x: torch.Tensor, size: int, generator: torch.Generator | None = None
) -> torch.Tensor:
    """A random size x size window of each image (RAD's crop, Laskin et al., 2020)."""
    flat, lead = _flat(x)
    n, c, h, w = flat.shape
    if size > h or size > w:
        raise ValueError(f"crop size {size} is larger than the image ({h}x{w})")
    dev = flat.device
    oy = torch.randint(0, h - size + 1, (n,), device=dev, generator=generator)
    ox = torch.randint(0, w - size + 1, (n,), device=dev, generator=generator)
    crop = crop_slices if dev.type == "cpu" else crop_gather
    return crop(flat, oy, ox, size).reshape(*lead, c, size, size)


def crop_gather(flat: torch.Tensor, oy: torch.Tensor, ox: torch.Tensor, size: int) -> torch.Tensor:
    """Windows at offsets (oy, ox) of images (n, C, H, W) by one gather: (n, C, s, s) in a
    channels-last layout. One kernel, for a GPU."""
    n, dev = flat.shape[0], flat.device
    rows = (oy[:, None] + torch.arange(size, device=dev))[:, :, None]  # (n, s, 1)
    cols = (ox[:, None] + torch.arange(size, device=dev))[:, None, :]  # (n, 1, s)
    out = flat[torch.arange(n, device=dev)[:, None, None], :, rows, cols]  # (n, s, s, C)
    return out.permute(0, 3, 1, 2)


def crop_slices(flat: torch.Tensor, oy: torch.Tensor, ox: torch.Tensor, size: int) -> torch.Tensor:
    """`crop_gather`'s windows, pixels and layout by one slice per image: 1.3-2.1 times
    faster on a CPU (`benchmarks/update_time.py --crop`, docs/benchmarks.md)."""
    hwc = flat.permute(0, 2, 3, 1)
    windows = [
        img[y : y + size, x : x + size]
        for img, y, x in zip(hwc, oy.tolist(), ox.tolist(), strict=True)
    ]
    return torch.stack(windows).permute(0, 3, 1, 2)


def center_crop(x: torch.Tensor, size: int) -> torch.Tensor:
    h, w = x.shape[-2:]
    top, left = (h - size) // 2, (w - size) // 2
    return x[..., top : top + size, left : left + size]


def symmetric_pad(x: torch.Tensor, pad: int) -> torch.Tensor:
    """Mirror-pads the last two axes by `pad`, the edge pixel included (TensorFlow's
    'SYMMETRIC' mode; torch's 'reflect' leaves the edge out)."""
    if pad == 0:
        return x
    x = torch.cat([x[..., :pad].flip(-1), x, x[..., -pad:].flip(-1)], dim=-1)
    return torch.cat([x[..., :pad, :].flip(-2), x, x[..., -pad:, :].flip(-2)], dim=-2)


PAD_MODES = ("replicate", "symmetric")


def pad_images(flat: torch.Tensor, pad: int, mode: str = "replicate") -> torch.Tensor:
    """Pads the last two axes by `pad` in the input's dtype (uint8 frames stay uint8, a
    quarter of float's bytes to move): 'replicate' repeats the edge pixel, 'symmetric'
    mirrors the image with the edge included (`symmetric_pad`)."""
    if mode == "replicate":
        return F.pad(flat, (pad, pad, pad, pad), mode="replicate") if pad else flat
    if mode == "symmetric":
        return symmetric_pad(flat, pad)
    raise ValueError(f"unknown pad mode {mode!r}; valid: {', '.join(PAD_MODES)}")


def random_shift(
    x: torch.Tensor,
    pad: int,
    generator: torch.Generator | None = None,
    mode: str = "replicate",
) -> torch.Tensor:
    """A random shift by up to `pad` pixels: pad, then crop back to H x W at a random offset
    per image (both axes drawn apart), in the input's dtype. DrQ (Kostrikov et al., 2020)
    pads by replicating the edge; PI-SAC's reference mirrors it (`mode="symmetric"`)."""
    flat, lead = _flat(x)
    padded = pad_images(flat, pad, mode)
    return random_crop(padded, flat.shape[-2], generator).reshape(*lead, *flat.shape[-3:])


def _frames(x: torch.Tensor) -> torch.Tensor:
    """(n, 3S, H, W) -> (n, S, 3, H, W)."""
    n, c, h, w = x.shape
    return x.reshape(n, c // 3, 3, h, w)


_LUMA = (0.299, 0.587, 0.114)


def _gray(frames: torch.Tensor) -> torch.Tensor:
    r, g, b = frames.unbind(-3)
    return (_LUMA[0] * r + _LUMA[1] * g + _LUMA[2] * b).unsqueeze(-3)


def random_grayscale(
    x: torch.Tensor, p: float = 0.3, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Each image turned to luminance with probability p (RAD's grayscale, p = 0.3)."""
    flat, lead = _flat(x.float())
    frames = _frames(flat)
    pick = torch.rand(flat.shape[0], device=flat.device, generator=generator) < p
    gray = _gray(frames).expand_as(frames)
    out = torch.where(pick[:, None, None, None, None], gray, frames)
    return out.reshape(*lead, *flat.shape[1:])


def random_rotate(
    x: torch.Tensor, p: float = 0.3, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Each image rotated by 90, 180 or 270 degrees with probability p (RAD's rotate)."""
    flat, lead = _flat(x.float())
    if flat.shape[-1] != flat.shape[-2]:
        raise ValueError(f"rotation needs square images, got {tuple(flat.shape[-2:])}")
    n = flat.shape[0]
    pick = torch.rand(n, device=flat.device, generator=generator) < p
    k = torch.randint(1, 4, (n,), device=flat.device, generator=generator) * pick
    out = flat.clone()
    for quarter in (1, 2, 3):
        sel = k == quarter
        if sel.any():
            out[sel] = torch.rot90(flat[sel], quarter, dims=(-2, -1))
    return out.reshape(*lead, *flat.shape[1:])


def random_color_jitter(
    x: torch.Tensor,
    brightness: float = 0.4,
    contrast: float = 0.4,
    saturation: float = 0.4,
    hue: float = 0.5,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Random brightness, contrast, saturation and hue per image (RAD's color jitter).

    Hue is rotated in YIQ space by an angle of up to hue * pi; values stay in [0, 255].
    """
    flat, lead = _flat(x.float())
    frames = _frames(flat) / 255.0  # (n, S, 3, H, W)
    n, dev = flat.shape[0], flat.device

    def factor(amount: float) -> torch.Tensor:
        u = torch.rand(n, device=dev, generator=generator)
        return (1.0 - amount + 2.0 * amount * u)[:, None, None, None, None]

    frames = frames * factor(brightness)
    mean = _gray(frames).mean(dim=(-3, -2, -1), keepdim=True)
    frames = (frames - mean) * factor(contrast) + mean
    gray = _gray(frames)
    frames = (frames - gray) * factor(saturation) + gray
    theta = (torch.rand(n, device=dev, generator=generator) * 2 - 1) * hue * math.pi
    to_yiq = torch.tensor(
        [[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]], device=dev
    )
    from_yiq = torch.linalg.inv(to_yiq)
    cos, sin = torch.cos(theta), torch.sin(theta)
    rot = torch.zeros(n, 3, 3, device=dev)
    rot[:, 0, 0] = 1.0
    rot[:, 1, 1], rot[:, 1, 2], rot[:, 2, 1], rot[:, 2, 2] = cos, -sin, sin, cos
    mix = from_yiq @ rot @ to_yiq  # (n, 3, 3)
    frames = torch.einsum("nij,nsjhw->nsihw", mix, frames)
    out = (frames.clamp(0.0, 1.0) * 255.0).reshape(flat.shape)
    return out.reshape(*lead, *flat.shape[1:])


VIEW_GENERATORS = ("crop", "grayscale", "rotate", "color_jitter")


def make_views(
    obs: torch.Tensor,
    num_views: int,
    generator_name: str,
    view_size: int,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """V views of each observation: (B, cams, 3S, H, W) -> (B, V, 3S, s, s), float in [0, 255].

    With one camera (DMC) all V views come from it, as the SMuCo paper makes its DMC views
    (Section 4.1: random crops of one rendered frame). With several cameras, view v uses
    camera v mod cams. 'crop' takes a random view_size window; the other generators take the
    centre view_size window and transform it at random.
    """
    b, cams = obs.shape[:2]
    src = obs[:, torch.arange(num_views, device=obs.device) % cams].float()  # (B, V, 3S, H, W)
    if generator_name == "crop":
        return random_crop(src, view_size, generator)
    src = center_crop(src, view_size)
    if generator_name == "grayscale":
        return random_grayscale(src, generator=generator)
    if generator_name == "rotate":
        return random_rotate(src, generator=generator)
    if generator_name == "color_jitter":
        return random_color_jitter(src, generator=generator)
    raise ValueError(
        f"unknown view generator {generator_name!r}; valid: {', '.join(VIEW_GENERATORS)}"
    )
