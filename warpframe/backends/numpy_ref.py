"""The NumPy oracle: ALM-APG and the primal-dual iteration in float64, written to be obviously correct rather than fast.

Every other backend is checked against this module. It solves with the maths of
:mod:`warpframe.model` (the explicit-column frame operator and its scatter adjoint, the group
projections), one vectorised step at a time, exactly as docs/design.md §3 writes them.
"""

from __future__ import annotations

import numpy as np

from ..kernels.filterbank import N_HIGH
from ..model import FrameOps, group_norm_sum, huber_grad, largest_eigenvalue, odd_weights, project
from ..topology import Topology
from .core import resolve_layout

name = "numpy"
FLOAT = np.float64


def op_norm_sq(ops: FrameOps, steps: int, seed: int) -> float:
    """‖W_high‖² from :func:`~warpframe.model.largest_eigenvalue` on W_highᵀ W_high, from three
    random columns."""
    x0 = np.random.default_rng(seed).standard_normal((ops.n, 3))
    return largest_eigenvalue(lambda x: ops.high_adjoint(ops.high(x)), x0, steps)


class SolverState:
    """ALM-APG state for one solve (docs/design.md §3), all in float64 NumPy."""

    device_name = "cpu"

    def __init__(self, ops: FrameOps, S_noisy: np.ndarray, *, lam: float, nu: float, w1: float, group: str,
                 odd_weight: float):
        self.ops = ops
        self.D = odd_weights(odd_weight)
        self.St = np.array(S_noisy, dtype=FLOAT)
        self.X = self.St.copy()
        self.y1 = np.zeros_like(self.St)
        n, d = self.St.shape
        self.y2 = np.zeros((n, N_HIGH, d))
        self.lam, self.nu, self.w1, self.group = float(lam), float(nu), float(w1), group
        self._high = None
        self.Xb = None  # the primal-dual extrapolation X̄, from the first pd_iterations
        self.Xc, self._cert = None, None  # the certified X̄ of the last certifying block, its (gap, E, entry half)

    def op_norm_sq(self, steps: int = 15, seed: int = 0) -> float:
        return op_norm_sq(self.ops, steps, seed)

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
        self._cert = None

    def dual_update(self, sigma: float) -> tuple[float, float]:
        """y ← y + σ(C − AS − Z) = P_β(η). Returns (Σ residual², energy of S)."""
        high = self.D * self.ops.high(self.X)
        y1 = self.w1 * huber_grad(sigma * (self.St - self.X) + self.y1, 1.0)
        y2 = project(self.y2 - sigma * high, self.nu, self.group)
        res = (float(np.sum((y1 - self.y1) ** 2)) + float(np.sum((y2 - self.y2) ** 2))) / sigma**2
        self.y1, self.y2 = y1, y2
        return res, self._energy(self.X - self.St, high)

    def pd_iterations(self, steps: np.ndarray, certify: bool = False) -> None:
        """Primal-dual iterations (docs/design.md §3b), one per row (σ, τ, θ); the dual is
        stored as y2 = −y, like ALM's. ``certify``: the last iteration also forms the certificate
        of the X̄ its dual step reads and the y2 it writes, and that X̄ becomes the solution."""
        if self.Xb is None:
            self.Xb = self.X.copy()
        rows = np.asarray(steps, dtype=FLOAT)
        self._cert = None
        for i, (sigma, tau, theta) in enumerate(rows):
            high = self.D * self.ops.high(self.Xb)
            self.y2 = project(self.y2 - sigma * high, self.nu, self.group)
            w = self.ops.high_adjoint(self.D * self.y2)
            if certify and i == len(rows) - 1:
                self.Xc, self._cert = self.Xb.copy(), self._pair_gap(self.Xb, high, w)
            shrink = 1.0 / (1.0 + tau * self.lam)
            u = shrink * (self.X + tau * w - self.St)
            X = self.St + u - np.clip(u, -tau * self.w1 * shrink, tau * self.w1 * shrink)
            self.Xb = X + theta * (X - self.X)
            self.X = X

    def certificate(self) -> tuple[float, float, float]:
        """(duality gap, E, the gap's entry half) of the pair the last certifying block formed."""
        if self._cert is None:
            raise RuntimeError("certificate() needs a block of pd_iterations run with certify=True, and no "
                               "iteration since.")
        return self._cert

    def gap(self) -> tuple[float, float]:
        """(duality gap, E(X)) of X and the dual y = −y2: G(X) + F(KX) + G*(−Kᵀy) with K = D W_high,
        G the fidelity about S̃ and F* the indicator of the (feasible) ν-balls."""
        return self._pair_gap(self.X, self.D * self.ops.high(self.X), self.ops.high_adjoint(self.D * self.y2))[:2]

    def _pair_gap(self, X: np.ndarray, high: np.ndarray, w: np.ndarray) -> tuple[float, float, float]:
        """(duality gap, E(X), the gap's entry half Σ g(z) + g*(w) − w·z) of X and y2, given
        high = D W_high X and w = −Kᵀy = (D W_high)ᵀ y2."""
        z = X - self.St
        conj = np.maximum(np.abs(w) - self.w1, 0.0) ** 2 / (2.0 * self.lam)
        fid, energy = self._fidelity(z), self._energy(z, high)
        entry = fid + float(np.sum(conj) - np.sum(w * z))
        gap = entry + energy - fid + float(np.sum(self.y2 * high))
        return gap, energy, entry

    def energy(self) -> float:
        """E(X) of the current iterate."""
        return self._energy(self.X - self.St, self.D * self.ops.high(self.X))

    def _fidelity(self, z: np.ndarray) -> float:
        return self.w1 * float(np.sum(np.abs(z))) + 0.5 * self.lam * float(np.sum(z * z))

    def _energy(self, z: np.ndarray, high: np.ndarray) -> float:
        return self._fidelity(z) + self.nu * group_norm_sum(high, self.group)

    def result(self) -> np.ndarray:
        return (self.X if self._cert is None else self.Xc).copy()

    def dual(self) -> tuple[np.ndarray, np.ndarray]:
        return self.y1.copy(), self.y2.copy()

    def set_dual(self, y1: np.ndarray, y2: np.ndarray) -> None:
        self.y1, self.y2 = np.array(y1, dtype=FLOAT), np.array(y2, dtype=FLOAT)

    def retarget(self, *, lam: float, nu: float) -> None:
        """Go on from the current iterate and dual at new λ and ν (y2 scaled into the new ball)."""
        self.y2 = self.y2 * (nu / self.nu)
        self.lam, self.nu = float(lam), float(nu)
        self.Xb = None

    def high_pass(self) -> None:
        self._high = self.ops.high(self.X)

    def high_pass_adjoint(self) -> None:
        if self._high is None:
            self.high_pass()
        self.ops.high_adjoint(self._high)

    def synchronize(self) -> None:
        pass

    def device_bytes(self) -> int:
        return 0


class NumpyBackend:
    """The :class:`~warpframe.backends.core.Backend` interface of the oracle; ``device`` and
    ``dtype`` are accepted and ignored (always the CPU, always float64)."""

    name = name

    def analysis(self, topo: Topology, S: np.ndarray, *, device=None, dtype=None) -> np.ndarray:
        return FrameOps(topo).analysis(np.asarray(S, dtype=FLOAT))

    def adjoint(self, topo: Topology, alpha: np.ndarray, *, device=None, dtype=None) -> np.ndarray:
        return FrameOps(topo).adjoint(np.asarray(alpha, dtype=FLOAT))

    def mesh(self, topo: Topology, *, device=None, dtype=None, reorder: bool = True, layout=None) -> FrameOps:
        """The oracle's operator; it reads the topology itself, so ``layout`` (checked) changes nothing."""
        resolve_layout(layout, "csr")
        return FrameOps(topo)

    def solver(self, mesh: FrameOps, S_noisy, *, lam, nu, w1, group, odd_weight) -> SolverState:
        return SolverState(mesh, S_noisy, lam=lam, nu=nu, w1=w1, group=group, odd_weight=odd_weight)


backend = NumpyBackend()
