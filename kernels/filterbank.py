"""The one-level tight wavelet frame filter bank on a vertex one-ring (DESIGN §1).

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


def irregular_weights() -> np.ndarray:
    """(7, 2) float64: for a non-regular vertex, alpha[r] = w[r,0] * S(v) + w[r,1] * mean(ring)."""
    return np.stack([FILTERS[:, 0], FILTERS[:, 1:].sum(axis=1)], axis=1)
