"""Quality metrics: the paper's SNR, mean face-normal angle θ, vertex RMS error."""

from __future__ import annotations

import numpy as np

from .kernels.layout import NORMAL_CANCEL
from .model import bbox_normalization, component_mean_edges
from .topology import HOST_BLOCK, Topology, squared_edge_lengths


def _area_vectors(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(m, 3) face cross products (2·area·normal) of V scaled by a power of two near 1/max|V|:
    the scaling is exact, so unit normals come out the same, without under- or overflow at
    coordinates near 1e±200. Computed coordinate by coordinate, ``HOST_BLOCK`` faces at a time,
    term for term as np.cross does (the same values)."""
    peak = float(np.max(np.abs(V))) if V.size else 0.0
    W = np.ldexp(V, -np.frexp(peak)[1]) if np.isfinite(peak) and peak > 0 else V
    X = np.ascontiguousarray(W.T)
    c = np.empty((3, F.shape[0]), dtype=W.dtype)
    for lo in range(0, F.shape[0], HOST_BLOCK):
        i0, i1, i2 = np.ascontiguousarray(F[lo : lo + HOST_BLOCK].T)  # gathers by contiguous indices
        a = [x[i0] for x in X]
        u = [x[i1] for x in X]
        v = [x[i2] for x in X]
        for j in range(3):
            u[j] -= a[j]
            v[j] -= a[j]
        for j in range(3):
            k, m = (j + 1) % 3, (j + 2) % 3
            out = c[j, lo : lo + HOST_BLOCK]
            np.multiply(u[k], v[m], out=out)
            out -= u[m] * v[k]
    return c.T  # (m, 3), a view of the (3, m) rows


def face_normals(vertices, faces) -> np.ndarray:
    """(m, 3) unit face normals (zero for zero-area faces)."""
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    c = np.ascontiguousarray(_area_vectors(V, F))  # rows of three, as the caller expects them
    nrm = np.linalg.norm(c, axis=1, keepdims=True)
    return np.divide(c, nrm, out=np.zeros_like(c), where=nrm > 0)


def vertex_normals(vertices, faces) -> np.ndarray:
    """(n, 3) area-weighted unit vertex normals (zero where undefined: no faces, or faces that
    cancel, ``kernels/layout.NORMAL_CANCEL``)."""
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    return _vertex_normals_from(_area_vectors(V, F), F, len(V))


def _vertex_normals_from(c: np.ndarray, F: np.ndarray, n: int) -> np.ndarray:
    # every face's contribution goes to its three corners, corner by corner in face order
    # (unbuffered, in place: no array of 3m items); zero where the faces cancel (NORMAL_CANCEL)
    N = np.zeros((n, 3))
    for j in range(3):
        Nj = np.zeros(n)
        for i in range(3):
            np.add.at(Nj, F[:, i], c[:, j])
        N[:, j] = Nj
    area = np.sqrt(np.einsum("ij,ij->i", c, c))
    total = np.zeros(n)
    for i in range(3):
        np.add.at(total, F[:, i], area)
    nrm = np.linalg.norm(N, axis=1, keepdims=True)
    return np.divide(N, nrm, out=np.zeros_like(N), where=nrm > NORMAL_CANCEL * total[:, None])


def mean_edge_length(vertices, faces) -> float:
    """Mean length of the undirected edges. ``faces`` may be a :class:`Topology`, whose CSR
    tables list each edge twice, so that no sort is needed."""
    if isinstance(faces, Topology):
        return float(np.mean(np.sqrt(squared_edge_lengths(vertices, faces))))
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    a, b = np.concatenate([F[:, 0], F[:, 1], F[:, 2]]), np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    n = max(len(V), 1)
    key = np.sort(np.minimum(a, b) * n + np.maximum(a, b))  # a sort and a mask: np.unique is far slower
    if not key.size:
        return float("nan")  # no faces: no edges
    key = key[np.r_[True, key[1:] != key[:-1]]]
    return float(np.mean(np.linalg.norm(np.take(V, key // n, axis=0) - np.take(V, key % n, axis=0), axis=1)))


def folded_faces(vertices, faces) -> np.ndarray:
    """(m,) bool: the faces whose normal points against the surface around them, that is against
    the sum of their three corners' area-weighted vertex normals (a fold, or a crease sharper
    than about 90°)."""
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    c = _area_vectors(V, F)  # the sign of the dot product needs no unit face normal
    vn = _vertex_normals_from(c, F, len(V))
    around = vn[F[:, 0]] + vn[F[:, 1]] + vn[F[:, 2]]
    return np.einsum("ij,ij->i", c, around) < 0


def surface_changes(before, after, topo: Topology) -> dict:
    """How far a result moved from its input on the mesh ``topo``, and whether it folded.

    ``folded_faces``: the faces of ``after`` that :func:`folded_faces` flags;
    ``new_folds``: those of them that are not folded in ``before``;
    ``max_displacement``: the largest vertex displacement, each in mean edge lengths of its own
    connected component of ``before`` (the unit the solver measures each component in: a small
    part beside a large one is not measured in the large one's edges; a component whose edges
    all have length 0, in the whole mesh's mean edge length); None if every edge has length 0;
    ``max_boundary_displacement``: the same over the vertices of open boundaries (0 without any).
    """
    A = np.asarray(before, dtype=np.float64)
    B = np.asarray(after, dtype=np.float64)
    folds = folded_faces(B, topo.faces)
    new = folds & ~folded_faces(A, topo.faces)
    ncomp, label = topo.components()
    edge = np.take(component_mean_edges(A, topo, label, np.ones(ncomp)), label)
    collapsed = (edge == 0) & (topo.valence > 0)  # edges all of length 0: the whole mesh's mean edge
    if np.any(collapsed):
        edge[collapsed] = mean_edge_length(A, topo)
    measured = edge > 0  # (isolated vertices do not move)
    if not np.any(measured):
        return {"folded_faces": int(folds.sum()), "new_folds": int(new.sum()), "max_displacement": None,
                "max_boundary_displacement": None}
    moved = np.zeros(len(A))
    moved[measured] = np.linalg.norm(B[measured] - A[measured], axis=1) / edge[measured]
    rim = topo.open_rim()
    return {"folded_faces": int(folds.sum()), "new_folds": int(new.sum()), "max_displacement": float(np.max(moved)),
            "max_boundary_displacement": float(np.max(moved[rim])) if np.any(rim) else 0.0}


def _shape_check(S, S_true):
    S = np.asarray(S, dtype=np.float64)
    T = np.asarray(S_true, dtype=np.float64)
    if S.shape != T.shape:
        raise ValueError(f"shapes differ: {S.shape} vs {T.shape}")
    return S, T


def snr(S, S_true, *, normalize: bool = True) -> float:
    """The paper's SNR in dB: ``-20 log10(‖S − S_true‖ / ‖S_true‖)``.

    With ``normalize`` (the default, for vertex positions), both are first centred on the
    bounding-box centre of ``S_true`` and divided by its diagonal.
    """
    S, T = _shape_check(S, S_true)
    if normalize and T.ndim == 2 and T.shape[1] == 3:
        c, s = bbox_normalization(T)
        S, T = (S - c) / s, (T - c) / s
    err = np.linalg.norm(S - T)
    ref = np.linalg.norm(T)
    if err == 0:
        return float("inf")
    return float(-20.0 * np.log10(err / ref))


def normal_error(vertices, faces, vertices_true) -> float:
    """θ: mean angle in degrees between corresponding face normals."""
    a = face_normals(vertices, faces)
    b = face_normals(vertices_true, faces)
    cos = np.clip(np.sum(a * b, axis=1), -1.0, 1.0)
    return float(np.degrees(np.mean(np.arccos(cos))))


def vertex_error(vertices, vertices_true) -> float:
    """Vertex RMS error relative to the bounding-box diagonal of ``vertices_true``."""
    S, T = _shape_check(vertices, vertices_true)
    _, diag = bbox_normalization(T)
    return float(np.sqrt(np.mean(np.sum((S - T) ** 2, axis=1))) / diag)
