"""Batch-time augmentations and view generators."""

import pytest
import torch
import torch.nn.functional as F

from algorithms.common.augment import (
    VIEW_GENERATORS,
    center_crop,
    crop_gather,
    crop_slices,
    make_views,
    pad_images,
    random_color_jitter,
    random_crop,
    random_grayscale,
    random_rotate,
    random_shift,
    symmetric_pad,
)


def coords(b=4, stack=3, h=10, w=10) -> torch.Tensor:
    """Images whose pixel (y, x) holds 16 * y + x in every channel."""
    grid = 16 * torch.arange(h)[:, None] + torch.arange(w)[None, :]
    return grid.expand(b, 3 * stack, h, w).clone().to(torch.uint8)


def test_random_crop_takes_contiguous_windows_shared_by_the_stack():
    x = coords()
    out = random_crop(x, 6, torch.Generator().manual_seed(0))
    assert out.shape == (4, 9, 6, 6) and out.dtype == torch.uint8
    for img in out.long():
        top, left = divmod(int(img[0, 0, 0]), 16)
        expect = 16 * (top + torch.arange(6))[:, None] + (left + torch.arange(6))[None, :]
        assert (img == expect).all()  # every channel, i.e. every stacked frame, same window
    with pytest.raises(ValueError, match="larger than the image"):
        random_crop(x, 11)


def test_random_crop_keeps_leading_axes():
    x = coords(b=6).reshape(2, 3, 9, 10, 10)
    assert random_crop(x, 8).shape == (2, 3, 9, 8, 8)


def test_random_shift_moves_by_at_most_pad():
    x = coords(b=64)
    out = random_shift(x, 2, torch.Generator().manual_seed(1)).long()
    assert out.shape == x.shape
    # Pixel (5, 5) comes from (5 + dy, 5 + dx) with |dy|, |dx| <= 2 (no clamping there).
    src_y, src_x = out[:, 0, 5, 5] // 16, out[:, 0, 5, 5] % 16
    assert ((src_y - 5).abs() <= 2).all() and ((src_x - 5).abs() <= 2).all()
    assert len(set(zip(src_y.tolist(), src_x.tolist()))) > 5


def test_the_crops_two_paths_give_the_same_pixels_and_layout():
    x = torch.randint(0, 256, (7, 9, 20, 20), dtype=torch.uint8)
    oy, ox = torch.randint(0, 9, (7,)), torch.randint(0, 9, (7,))
    a, b = crop_slices(x, oy, ox, 12), crop_gather(x, oy, ox, 12)
    assert torch.equal(a, b) and a.stride() == b.stride()


@pytest.mark.parametrize("mode", ["replicate", "symmetric"])
def test_the_shift_pads_in_the_frames_dtype_as_the_float_pads_do(mode):
    x = torch.randint(0, 256, (3, 6, 11, 11), dtype=torch.uint8)
    expected = F.pad(x.float(), (4,) * 4, mode="replicate") if mode == "replicate" else None
    if expected is None:
        expected = symmetric_pad(x.float(), 4)
    padded = pad_images(x, 4, mode)
    assert padded.dtype == torch.uint8 and torch.equal(padded.float(), expected)
    shifted = random_shift(x, 4, torch.Generator().manual_seed(0), mode)
    assert shifted.dtype == torch.uint8 and shifted.shape == x.shape
    with pytest.raises(ValueError, match="unknown pad mode 'zero'; valid: replicate, symmetric"):
        pad_images(x, 4, "zero")


def test_center_crop():
    out = center_crop(coords(), 4).long()
    assert out.shape[-2:] == (4, 4) and int(out[0, 0, 0, 0]) == 16 * 3 + 3


def test_grayscale_rotate_jitter_keep_shape_and_range():
    torch.manual_seed(0)
    x = torch.randint(0, 256, (32, 6, 12, 12), dtype=torch.uint8)
    g = random_grayscale(x, p=1.0)
    frames = g.reshape(32, 2, 3, 12, 12)
    assert torch.allclose(frames[:, :, 0], frames[:, :, 1]) and torch.allclose(
        frames[:, :, 1], frames[:, :, 2]
    )
    assert torch.equal(random_grayscale(x, p=0.0), x.float())

    r = random_rotate(x, p=1.0)
    rotated_ok = [
        any(torch.equal(r[i], torch.rot90(x[i].float(), k, dims=(-2, -1))) for k in (1, 2, 3))
        for i in range(32)
    ]
    assert all(rotated_ok)

    j = random_color_jitter(x)
    assert j.shape == x.shape and j.min() >= 0 and j.max() <= 255
    assert not torch.allclose(j, x.float())
    # no change at all when every amount is zero
    same = random_color_jitter(x, brightness=0, contrast=0, saturation=0, hue=0)
    assert torch.allclose(same, x.float(), atol=1e-3)


@pytest.mark.parametrize("name", VIEW_GENERATORS)
def test_make_views_shapes(name):
    obs = torch.randint(0, 256, (5, 1, 9, 20, 20), dtype=torch.uint8)
    views = make_views(obs, 4, name, 16)
    assert views.shape == (5, 4, 9, 16, 16) and views.dtype == torch.float32


def test_crop_views_differ_and_cameras_cycle():
    obs = coords(b=2).reshape(2, 1, 9, 10, 10)
    views = make_views(obs, 8, "crop", 6, torch.Generator().manual_seed(0))
    corners = {int(v) for v in views[0, :, 0, 0, 0]}
    assert len(corners) > 1  # V random crops of one frame are different views
    two_cams = torch.stack([torch.zeros(9, 8, 8), torch.full((9, 8, 8), 7.0)])[None].to(torch.uint8)
    v = make_views(two_cams, 3, "crop", 8)
    assert [int(v[0, k].max()) for k in range(3)] == [0, 7, 0]
    with pytest.raises(ValueError, match="valid: crop"):
        make_views(two_cams, 2, "blur", 8)
