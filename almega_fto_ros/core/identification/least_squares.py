"""Stage 5 of the identification: weighted least squares through normal equations.

``F(tau) = W_b theta_b + Phi c`` (the package docstring, stage 5): the rows of joint i weighted
by 1 / sigma_i, solved and factored with the columns scaled to unit diagonal; the excitation
check (condition number, least excited parameters) of stage 4.
"""

import math
from typing import List, Optional, Tuple

import numpy as np

from .samples import Prepared


def block_columns(blocks: List[np.ndarray], M: int, n: int) -> np.ndarray:
    """Return the stacked (M n, sum k_i) matrix of per-joint column blocks (M, k_i)."""
    widths = [b.shape[1] for b in blocks]
    A = np.zeros((M, n, sum(widths)))
    col = 0
    for i, (b, w) in enumerate(zip(blocks, widths)):
        A[:, i, col:col + w] = b
        col += w
    return A.reshape(M * n, sum(widths))


def excitation_names(A: np.ndarray, names: List[str], limit: float) -> Tuple[float, List[str]]:
    """Return (condition number, names of the least excited parameters) of scaled columns."""
    norms = np.linalg.norm(A, axis=0)
    unseen = [names[k] for k in np.flatnonzero(norms <= 1e-12 * max(norms.max(), 1e-300))]
    if unseen:
        return math.inf, unseen
    _, s, Vt = np.linalg.svd(A / norms, full_matrices=False)
    cond = float(s[0] / s[-1]) if s[-1] > 0 else math.inf
    weak = np.flatnonzero(s < s[0] / limit)
    if weak.size == 0:
        weak = np.array([s.size - 1])
    picked: List[str] = []
    for k in weak[::-1]:
        v = np.abs(Vt[k])
        for j in np.argsort(v)[::-1][:3]:
            if v[j] > 0.25 and names[j] not in picked:
                picked.append(names[j])
    return cond, picked


def stride_of(prepared: Prepared) -> int:
    """Return the grid stride between consecutive rows of a segment."""
    for seg in prepared.segments:
        if len(seg.keep) > 1:
            return int(np.min(np.diff(seg.keep)))
    return 1


def solve_upper(R: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve R x = b for upper-triangular R (least squares if R is singular)."""
    from scipy.linalg import solve_triangular
    if R.size == 0:
        return np.zeros(0)
    try:
        x = solve_triangular(R, b)
        if np.all(np.isfinite(x)):
            return x
    except (ValueError, np.linalg.LinAlgError):
        pass
    return np.linalg.lstsq(R, b, rcond=None)[0]


class NormalEquations:
    """Weighted least squares of ``F(tau) = W_b theta_b + Phi c`` through normal equations.

    The per-joint Gram matrices of the rigid-body columns are formed once; the friction
    blocks (one per joint, a few columns) change with the friction iterations. Unknowns are
    ordered [c (joint by joint); theta_b]. The normal matrix is solved and factored with its
    columns scaled to unit diagonal (condition number of the scaled regressor squared: about
    1e4-1e6 here, far from double precision's limit).
    """

    def __init__(self, W: np.ndarray, tau: np.ndarray) -> None:
        M, n = tau.shape
        self.M, self.n = M, n
        self.p = W.shape[1]
        self.W = W.reshape(M, n, self.p)
        self.tau = tau
        self.WW = np.stack([self.W[:, i].T @ self.W[:, i] for i in range(n)])
        self.Wy = np.stack([self.W[:, i].T @ tau[:, i] for i in range(n)])
        self.yy = np.einsum('mi,mi->i', tau, tau)

    def rigid(self, x: np.ndarray) -> np.ndarray:
        """Return the rigid-body torque (M, n) of the solution x = [c; theta_b]."""
        return np.einsum('mip,p->mi', self.W, x[x.size - self.p:])

    def _system(self, blocks: List[np.ndarray], sigma: np.ndarray):
        """Return (N, g, b^T b) of the weighted problem, unknowns [c; theta_b]."""
        widths = [b.shape[1] for b in blocks]
        m_c = sum(widths)
        N = np.zeros((m_c + self.p, m_c + self.p))
        g = np.zeros(m_c + self.p)
        w2 = 1.0 / sigma ** 2
        col = 0
        for i, (B, k) in enumerate(zip(blocks, widths)):
            Wi = self.W[:, i]
            sl = slice(col, col + k)
            N[sl, sl] = w2[i] * (B.T @ B)
            cross = w2[i] * (B.T @ Wi)
            N[sl, m_c:] = cross
            N[m_c:, sl] = cross.T
            g[sl] = w2[i] * (B.T @ self.tau[:, i])
            col += k
        N[m_c:, m_c:] = np.einsum('i,ipq->pq', w2, self.WW)
        g[m_c:] = w2 @ self.Wy
        return N, g, float(w2 @ self.yy), m_c

    def solve(self, blocks: List[np.ndarray], sigma: np.ndarray,
              free: Optional[np.ndarray] = None) -> np.ndarray:
        """Return the weighted least-squares solution [c; theta_b] (held c at 0)."""
        N, g, _, m_c = self._system(blocks, sigma)
        keep = np.ones(N.shape[0], dtype=bool)
        if free is not None:
            keep[:m_c] = free
        d = 1.0 / np.sqrt(np.maximum(np.diag(N)[keep], 1e-300))
        Ns = N[np.ix_(keep, keep)] * d[:, None] * d[None, :]
        x = np.zeros(N.shape[0])
        x[keep] = d * np.linalg.lstsq(Ns, d * g[keep], rcond=1e-13)[0]
        return x

    def factor(self, blocks: List[np.ndarray], sigma: np.ndarray, free: np.ndarray):
        """Return R11, R12, R22, z1, z2 and the rest with ||A x - b||^2 = ||R x - z||^2 + rest.

        R is the Cholesky factor (upper) of the normal matrix of the free columns, ordered
        [c_free; theta_b]; R11 is the c block, R22 the theta_b block.
        """
        N, g, bb, m_c = self._system(blocks, sigma)
        keep = np.concatenate([free, np.ones(self.p, dtype=bool)])
        N, g = N[np.ix_(keep, keep)], g[keep]
        k = int(np.count_nonzero(free))
        d = 1.0 / np.sqrt(np.maximum(np.diag(N), 1e-300))
        Ns = N * d[:, None] * d[None, :]
        try:
            L = np.linalg.cholesky(Ns)
        except np.linalg.LinAlgError:
            L = np.linalg.cholesky(Ns + 1e-12 * np.eye(Ns.shape[0]))
        R = (L / d[:, None]).T                 # N = R^T R, R upper triangular
        from scipy.linalg import solve_triangular
        z = solve_triangular(R.T, g, lower=True)
        return R[:k, :k], R[:k, k:], R[k:, k:], z[:k], z[k:], bb - float(z @ z)

    def weighted_rss(self, blocks: List[np.ndarray], sigma: np.ndarray,
                     x: np.ndarray) -> float:
        """Return the weighted residual sum of squares of x = [c; theta_b]."""
        return float(np.sum(self.joint_rms(blocks, x) ** 2 * self.M / sigma ** 2))

    def joint_rms(self, blocks: List[np.ndarray], x: np.ndarray) -> np.ndarray:
        """Return the residual RMS per joint of x = [c; theta_b] [N·m]."""
        theta = x[x.size - self.p:]
        out = np.zeros(self.n)
        col = 0
        for i, B in enumerate(blocks):
            k = B.shape[1]
            r = self.tau[:, i] - self.W[:, i] @ theta - B @ x[col:col + k]
            out[i] = math.sqrt(float(r @ r) / self.M)
            col += k
        return np.maximum(out, 1e-9)


# --- observers on a recording ----------------------------------------------------------------
