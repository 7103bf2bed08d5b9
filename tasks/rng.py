"""numpy RandomState states as plain python values, so that a checkpoint holding them loads
with `torch.load(..., weights_only=True)`.

numpy's legacy state is ('MT19937', key: uint32 array (624,), pos, has_gauss, cached_gaussian):
the key becomes a list of python ints (624 of them) and the rest python scalars; the inverse
gives back the same generator, bit for bit.
"""

from __future__ import annotations

import numpy as np


def plain_random_state(state: tuple) -> tuple:
    """`RandomState.get_state()` -> a tuple of str, list[int], int, int, float."""
    name, key, pos, has_gauss, gauss = state
    return str(name), key.tolist(), int(pos), int(has_gauss), float(gauss)


def numpy_random_state(state: tuple) -> tuple:
    """The inverse of `plain_random_state`: what `RandomState.set_state` takes."""
    name, key, pos, has_gauss, gauss = state
    return name, np.array(key, dtype=np.uint32), pos, has_gauss, gauss
