"""The NumPy oracle: float64, written to be obviously correct rather than fast.

Every other backend is checked against this module. The analysis builds the paper's data
columns explicitly and multiplies by the filter matrix; the adjoint is the literal transpose of
that construction, done as a scatter with ``np.add.at`` (the fast backends use a gather, so the
two are independent implementations).
"""

from __future__ import annotations

import numpy as np

from ..kernels.filterbank import FILTERS, N_HIGH
from ..topology import ISOLATED, Topology

name = "numpy"
FLOAT = np.float64


class FrameOps:
    """W, Wᵀ and the high-pass part on one topology, in float64."""

    def __init__(self, topo: Topology):
        self.topo = topo
        self.n = topo.n_vertices
        self.reg = np.flatnonzero(topo.regular)
        self.rings = topo.regular_rings()
        self.rows = topo.row_of_entries()
        self.nbrs = topo.neighbors.astype(np.int64)
        other = ~topo.regular & (topo.kind != ISOLATED)
        self.other = np.flatnonzero(other)
        self.other_entry = other[self.rows]
        self.isolated = np.flatnonzero(topo.kind == ISOLATED)
        self.valence = topo.valence.astype(np.float64)

    def columns(self, S: np.ndarray) -> np.ndarray:
        """(n, 7, d): the data column [S(v), S(P1), ..., S(P6)] of every vertex."""
        n, d = S.shape
        cols = np.empty((n, 7, d))
        cols[:, 0] = S
        cols[self.reg, 1:] = S[self.rings]
        sums = np.zeros((n, d))
        np.add.at(sums, self.rows[self.other_entry], S[self.nbrs[self.other_entry]])
        mean = sums[self.other] / self.valence[self.other, None]
        cols[self.other, 1:] = mean[:, None, :]
        cols[self.isolated, 1:] = S[self.isolated, None, :]
        return cols

    def analysis(self, S: np.ndarray) -> np.ndarray:
        return np.einsum("rj,njd->nrd", FILTERS, self.columns(S))

    def adjoint(self, alpha: np.ndarray) -> np.ndarray:
        n, _, d = alpha.shape
        cb = np.einsum("rj,nrd->njd", FILTERS[: alpha.shape[1]], alpha)
        out = cb[:, 0].copy()
        np.add.at(out, self.rings, cb[self.reg, 1:])
        share = cb[:, 1:].sum(axis=1)
        contrib = share[self.rows[self.other_entry]] / self.valence[self.rows[self.other_entry], None]
        np.add.at(out, self.nbrs[self.other_entry], contrib)
        out[self.isolated] += share[self.isolated]
        return out

    def high(self, S: np.ndarray) -> np.ndarray:
        """(n, 6, d): high-pass rows 2-7 only."""
        return self.analysis(S)[:, 1:]

    def high_adjoint(self, a: np.ndarray) -> np.ndarray:
        full = np.zeros((a.shape[0], 7, a.shape[2]))
        full[:, 1:] = a
        return self.adjoint(full)


def odd_weights(odd_weight: float) -> np.ndarray:
    """(6, 1) row weights D of the regulariser's operator D W_high: 1 for the even rows 2-4,
    ``odd_weight`` for the odd (antisymmetric, first-difference) rows 5-7."""
    return np.array([1.0, 1.0, 1.0, odd_weight, odd_weight, odd_weight])[:, None]


def project(eta: np.ndarray, radius: float, group: str) -> np.ndarray:
    """Projection of (n, 6, d) coefficients onto the dual ball of the group norm."""
    if group == "none":
        return np.clip(eta, -radius, radius)
    if group == "coordinate":
        norm = np.sqrt(np.sum(eta * eta, axis=1, keepdims=True))
    elif group == "vertex":
        norm = np.sqrt(np.sum(eta * eta, axis=(1, 2), keepdims=True))
    else:
        raise ValueError(f"unknown group {group!r}")
    scale = np.where(norm > radius, radius / np.where(norm > 0, norm, 1.0), 1.0)
    return eta * scale


def shrink(eta: np.ndarray, radius: float, group: str) -> np.ndarray:
    """The group soft-threshold T(eta) = eta - project(eta)."""
    return eta - project(eta, radius, group)


def group_norm_sum(alpha: np.ndarray, group: str) -> float:
    """Σ over groups of ‖alpha_group‖₂ for (n, 6, d) coefficients."""
    if group == "none":
        return float(np.sum(np.abs(alpha)))
    if group == "coordinate":
        return float(np.sum(np.sqrt(np.sum(alpha * alpha, axis=1))))
    if group == "vertex":
        return float(np.sum(np.sqrt(np.sum(alpha * alpha, axis=(1, 2)))))
    raise ValueError(f"unknown group {group!r}")


def huber_grad(x: np.ndarray, beta: float) -> np.ndarray:
    """Derivative of the Huber function: the clip to [-beta, beta]."""
    return np.clip(x, -beta, beta)


class SolverState:
    """ALM-APG state for one solve (DESIGN §3), all in float64 NumPy."""

    def __init__(self, topo: Topology, S_noisy: np.ndarray, *, lam: float, nu: float, w1: float, group: str,
                 odd_weight: float = 1.0):
        self.ops = FrameOps(topo)
        self.D = odd_weights(odd_weight)
        self.St = np.array(S_noisy, dtype=FLOAT)
        self.X = self.St.copy()
        self.y1 = np.zeros_like(self.St)
        n, d = self.St.shape
        self.y2 = np.zeros((n, N_HIGH, d))
        self.lam, self.nu, self.w1, self.group = float(lam), float(nu), float(w1), group

    def op_norm_sq(self, iters: int = 30, seed: int = 0) -> float:
        x = np.random.default_rng(seed).standard_normal((self.ops.n, 1))
        x /= np.linalg.norm(x)
        val = 0.0
        for _ in range(iters):
            x = self.ops.high_adjoint(self.ops.high(x))
            val = float(np.linalg.norm(x))
            if val == 0.0:
                return 0.0
            x /= val
        return val

    def grad(self, Yb: np.ndarray, sigma: float) -> np.ndarray:
        """∇H(Yb) = -Aᵀ(η - T_β(η)) + λ(Yb - S̃)."""
        g1 = self.w1 * huber_grad(sigma * (self.St - Yb) + self.y1, 1.0)
        g2 = project(self.y2 - sigma * self.D * self.ops.high(Yb), self.nu, self.group)
        return -(g1 + self.ops.high_adjoint(self.D * g2)) + self.lam * (Yb - self.St)

    def apg(self, sigma: float, tau: float, iters: int) -> None:
        X_prev = self.X
        X = self.X
        t_prev, t = 1.0, 1.0
        for _ in range(iters):
            Yb = X + ((t_prev - 1.0) / t) * (X - X_prev)
            X_prev, X = X, Yb - tau * self.grad(Yb, sigma)
            t_prev, t = t, (1.0 + np.sqrt(1.0 + 4.0 * t * t)) / 2.0
        self.X = X

    def dual_update(self, sigma: float) -> tuple[float, float]:
        """y ← y + σ(C − AS − Z) = P_β(η). Returns (Σ residual², energy of S)."""
        high = self.D * self.ops.high(self.X)
        y1 = self.w1 * huber_grad(sigma * (self.St - self.X) + self.y1, 1.0)
        y2 = project(self.y2 - sigma * high, self.nu, self.group)
        res = (float(np.sum((y1 - self.y1) ** 2)) + float(np.sum((y2 - self.y2) ** 2))) / sigma**2
        self.y1, self.y2 = y1, y2
        r = self.X - self.St
        energy = self.w1 * float(np.sum(np.abs(r))) + 0.5 * self.lam * float(np.sum(r * r))
        energy += self.nu * group_norm_sum(high, self.group)
        return res, energy

    def result(self) -> np.ndarray:
        return self.X.copy()


def analysis(topo: Topology, S: np.ndarray, *, device=None, dtype=None) -> np.ndarray:
    return FrameOps(topo).analysis(np.asarray(S, dtype=FLOAT))


def adjoint(topo: Topology, alpha: np.ndarray, *, device=None, dtype=None) -> np.ndarray:
    return FrameOps(topo).adjoint(np.asarray(alpha, dtype=FLOAT))


def make_solver(topo: Topology, S_noisy: np.ndarray, *, lam, nu, w1, group, odd_weight=1.0, device=None, dtype=None) -> SolverState:
    return SolverState(topo, S_noisy, lam=lam, nu=nu, w1=w1, group=group, odd_weight=odd_weight)
