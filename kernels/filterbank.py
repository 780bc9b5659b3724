"""The one-level tight wavelet frame filter bank on a vertex one-ring (docs/design.md §1).

Row 0 is the low-pass filter, rows 1-6 the high-pass filters. Column 0 weights the centre
vertex, columns 1-6 the ring neighbours P1..P6 in cyclic order. This is the single definition
that ``warpframe.frame`` and every kernel (as an array argument) read.
"""

import numpy as np

_S3 = np.sqrt(3.0)
_S6 = np.sqrt(6.0)
_S2 = np.sqrt(2.0)

FILTERS = (1.0 / 8.0) * np.array(
    [
        [2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0],
        [2.0, -1.0, -1.0, 1.0, -1.0, -1.0, 1.0],
        [2.0, 1.0, -1.0, -1.0, 1.0, -1.0, -1.0],
        [2.0, -1.0, 1.0, -1.0, -1.0, 1.0, -1.0],
        [0.0, -2 * _S3 / 3, -2 * _S3 / 3, -2 * _S3 / 3, 2 * _S3 / 3, 2 * _S3 / 3, 2 * _S3 / 3],
        [0.0, _S6 / 3, _S6 / 3, -2 * _S6 / 3, -_S6 / 3, -_S6 / 3, 2 * _S6 / 3],
        [0.0, _S2, -_S2, 0.0, -_S2, _S2, 0.0],
    ],
    dtype=np.float64,
)
FILTERS.setflags(write=False)

#: Reconstruction row r with r @ FILTERS = [1, 0, 0, 0, 0, 0, 0].
RECONSTRUCT = np.array([1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
RECONSTRUCT.setflags(write=False)

N_ROWS = 7
N_HIGH = 6


def extended_table() -> np.ndarray:
    """(7, 8): columns 0-6 are FILTERS; column 7 is Σ_{j=1..6} FILTERS[r, j], the weight of the
    ring mean that fills all six slots of a non-regular vertex."""
    return np.concatenate([FILTERS, FILTERS[:, 1:].sum(axis=1, keepdims=True)], axis=1)


def transposed_table(np_dtype) -> np.ndarray:
    """(8, 7) array ``MT[j, r] = extended_table()[r, j]``: what the adjoint gathers read when the
    column is only known at run time (the slot of a vertex in its neighbour's ring)."""
    return np.ascontiguousarray(extended_table().T, dtype=np_dtype)
