"""Batched float64 math of the vectorized executor: B episodes at once, no per-episode Python.

Each function is the stacked form of a single-episode one (cited in its
docstring) and is tested against it (``tests/test_engine_vectorized.py``):
DH kinematics of :class:`spjctl.kinematics.DHChain` (fMe, eJe (22)), the
projection of :func:`spjctl.target.project`, L_s (3), the roll error of
:func:`spjctl.geometry.roll_error`, the twist transform, the adaptive gain (24)
and the pseudo-inverse rule of :func:`spjctl.laws.pinv_solve` (singular values
at or below 1e-6 x the largest dropped, cond from the smallest kept).
"""

from __future__ import annotations

import math

import numpy as np

from spjctl.kinematics import DHChain
from spjctl.laws import PINV_RCOND

Array = np.ndarray


def fk_and_jacobian(chain: DHChain, q: Array) -> tuple[Array, Array, Array]:
    """(fRe (B,3,3), fte (B,3), eJe (B,6,n)) of ``chain`` at joint positions q (B, n).

    The same algebra as :meth:`DHChain.fMe` / :meth:`DHChain.eJe`: frame i =
    frame i-1 . Rz(theta) Tz(d) Tx(a) Rx(alpha), theta = sign q + offset; the
    geometric Jacobian's columns [z_i x (p_e - p_i); z_i], turned into the
    end-effector frame.
    """
    B = q.shape[0]
    base = chain.base
    R = np.broadcast_to(base[:3, :3], (B, 3, 3)).copy()
    p = np.broadcast_to(base[:3, 3], (B, 3)).copy()
    zs, ps = [], []
    for i, r in enumerate(chain.rows):
        zs.append(R[:, :, 2] * r.sign)
        ps.append(p)
        th = r.sign * q[:, i] + r.offset
        ct, st = np.cos(th), np.sin(th)
        ca, sa = math.cos(r.alpha), math.sin(r.alpha)
        A = np.empty((B, 3, 3))
        A[:, 0, 0], A[:, 0, 1], A[:, 0, 2] = ct, -st * ca, st * sa
        A[:, 1, 0], A[:, 1, 1], A[:, 1, 2] = st, ct * ca, -ct * sa
        A[:, 2, 0], A[:, 2, 1], A[:, 2, 2] = 0.0, sa, ca
        o = np.stack((r.a * ct, r.a * st, np.full(B, r.d)), axis=1)
        p = p + np.einsum("bij,bj->bi", R, o)
        R = np.matmul(R, A)
    tool = chain.tool
    Re = np.matmul(R, tool[:3, :3])
    pe = p + np.einsum("bij,j->bi", R, tool[:3, 3])
    Z = np.stack(zs, axis=2)  # (B, 3, n)
    P = pe[:, :, None] - np.stack(ps, axis=2)
    fJv = np.cross(Z, P, axis=1)
    ReT = np.swapaxes(Re, 1, 2)
    J = np.empty((B, 6, chain.n))
    J[:, :3] = np.matmul(ReT, fJv)
    J[:, 3:] = np.matmul(ReT, Z)
    return Re, pe, J


def compose(Ra: Array, ta: Array, Rb: Array, tb: Array) -> tuple[Array, Array]:
    """(R, t) of aMb . bMc for stacked rotations (B,3,3) and translations (B,3); b may be shared."""
    R = np.matmul(Ra, Rb)
    t = ta + (np.einsum("bij,j->bi", Ra, tb) if tb.ndim == 1 else np.einsum("bij,bj->bi", Ra, tb))
    return R, t


def relative(Ra: Array, ta: Array, Rb: Array, tb: Array) -> tuple[Array, Array]:
    """(R, t) of inv(fMa) . fMb, the pose of b seen from a (cMo = inv(fMc) fMo)."""
    RaT = np.swapaxes(Ra, 1, 2)
    return np.matmul(RaT, Rb), np.einsum("bij,bj->bi", RaT, tb - ta)


def project(R: Array, t: Array, points_o: Array) -> tuple[Array, Array]:
    """Normalized coordinates (B, 2k) (x0, y0, x1, ...) and depths (B, k) of object points (k, 3)."""
    P = np.einsum("kj,bij->bki", points_o, R) + t[:, None, :]
    Z = P[:, :, 2]
    s = P[:, :, :2] / Z[:, :, None]
    return s.reshape(len(R), -1), Z


def interaction(s: Array, Z: Array) -> Array:
    """Stacked L_s (3): (B, 2k, 6) from s (B, 2k) and Z (B, k)."""
    B, k = Z.shape
    x, y = s[:, 0::2], s[:, 1::2]
    iz = 1.0 / Z
    L = np.empty((B, k, 2, 6))
    L[:, :, 0, 0] = -iz
    L[:, :, 0, 1] = 0.0
    L[:, :, 0, 2] = x * iz
    L[:, :, 0, 3] = x * y
    L[:, :, 0, 4] = -(1.0 + x * x)
    L[:, :, 0, 5] = y
    L[:, :, 1, 0] = 0.0
    L[:, :, 1, 1] = -iz
    L[:, :, 1, 2] = y * iz
    L[:, :, 1, 3] = 1.0 + y * y
    L[:, :, 1, 4] = -x * y
    L[:, :, 1, 5] = -x
    return L.reshape(B, 2 * k, 6)


def roll_error(cdR: Array, cR: Array) -> Array:
    """delta = atan2(R[1,0], R[0,0]) of R = cdR cR^T (SPEC section 2), per episode."""
    r10 = np.einsum("bj,bj->b", cdR[:, 1, :], cR[:, 0, :])
    r00 = np.einsum("bj,bj->b", cdR[:, 0, :], cR[:, 0, :])
    return np.arctan2(r10, r00)


def twist(R: Array, t: Array) -> Array:
    """Stacked aVb = [[R, [t]x R], [0, R]] (6x6) of aMb."""
    B = R.shape[0]
    S = np.zeros((B, 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -t[:, 2], t[:, 1]
    S[:, 1, 0], S[:, 1, 2] = t[:, 2], -t[:, 0]
    S[:, 2, 0], S[:, 2, 1] = -t[:, 1], t[:, 0]
    V = np.zeros((B, 6, 6))
    V[:, :3, :3] = R
    V[:, :3, 3:] = np.matmul(S, R)
    V[:, 3:, 3:] = R
    return V


def adaptive_gain(x: Array, lam0: Array, lam_inf: Array, slope0: Array) -> Array:
    """(24) per episode: (l0 - linf) exp(-l0' x / (l0 - linf)) + linf (l0 when l0 == linf)."""
    d = lam0 - lam_inf
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = d * np.exp(-slope0 * x / d) + lam_inf
    return np.where(d == 0.0, lam0, lam)


def pinv_solve(J: Array, e: Array) -> tuple[Array, Array, Array]:
    """(J^+ e (B, n), rank (B,), cond (B,)) with :func:`spjctl.laws.pinv_solve`'s rule.

    One stacked SVD (the LAPACK routine the single-episode path calls, once per
    matrix); rows with a non-finite J are returned as NaN for the caller to name.
    """
    B, _m, _n = J.shape
    bad = ~np.isfinite(J.reshape(B, -1).sum(axis=1))
    if bad.any():
        J = J.copy()
        J[bad] = 0.0
    U, sv, Vt = np.linalg.svd(J, full_matrices=False)
    s0 = sv[:, 0]
    keep = sv > (PINV_RCOND * s0)[:, None]
    rank = keep.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(keep, np.einsum("bi,bij->bj", e, U) / np.where(keep, sv, 1.0), 0.0)
        u = np.einsum("bj,bjk->bk", w, Vt)
        smin = np.take_along_axis(sv, np.maximum(rank - 1, 0)[:, None], axis=1)[:, 0]
        cond = np.where(rank > 0, s0 / smin, math.inf)
    zero = s0 == 0.0
    if zero.any():
        u[zero] = 0.0
    if bad.any():
        u[bad] = math.nan
        cond[bad] = math.nan
    return u, rank, cond


def pinv_matrix(J: Array) -> tuple[Array, Array, Array]:
    """(J^+ (B, n, m), rank, cond) with :func:`spjctl.laws.pinv`'s rule."""
    U, sv, Vt = np.linalg.svd(J, full_matrices=False)
    s0 = sv[:, 0]
    keep = sv > (PINV_RCOND * s0)[:, None]
    rank = keep.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(keep, 1.0 / np.where(keep, sv, 1.0), 0.0)
        P = np.einsum("bji,bj,bkj->bik", Vt, inv, U)
        smin = np.take_along_axis(sv, np.maximum(rank - 1, 0)[:, None], axis=1)[:, 0]
        cond = np.where(rank > 0, s0 / smin, math.inf)
    return P, rank, cond


def lstsq_solve(J: Array, e: Array, cmax: Array) -> tuple[Array, Array, Array]:
    """:func:`pinv_solve` at half the cost where J is clearly of full column rank.

    Rank and an estimate of cond come from the eigenvalues of J^T J (2 us); a
    full-rank J (sigma_min > 2e-6 sigma_max) is solved by Householder QR (the
    least-squares solution J^+ e is, within cond x eps ~1e-11 relative, the
    SVD's). The eigenvalues square the condition number, so the estimate is
    only used to skip work: cond is computed exactly (singular values) where
    the estimate could reach ``cmax`` (the episode's largest so far) -- the only
    cond values the metrics keep are maxima -- and everything else (rank
    deficiency, a ratio near the 1e-6 threshold, non-finite J) takes the SVD.
    """
    B = J.shape[0]
    fin = np.isfinite(J.reshape(B, -1).sum(axis=1))
    Jf = np.where(fin[:, None, None], J, 0.0)
    ev = np.linalg.eigvalsh(np.matmul(np.swapaxes(Jf, 1, 2), Jf))
    top = ev[:, -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = ev[:, 0] / top
        est = np.sqrt(1.0 / ratio)
    easy = fin & (top > 0.0) & (ratio > 4e-12) & (est < 1e6)
    u = np.empty((B, J.shape[2]))
    rank = np.full(B, J.shape[2])
    cond = est.copy()
    ix = np.flatnonzero(easy)
    if ix.size:
        Q, R = np.linalg.qr(Jf[ix])
        u[ix] = np.linalg.solve(R, np.einsum("bij,bi->bj", Q, e[ix])[..., None])[..., 0]
        # eigvalsh's error in cond is ~eps cond^2 relative: below that margin the estimate
        # cannot reach the running maximum.
        e_ix = est[ix]
        near = ix[e_ix * (1.0 + 1e-12 * e_ix * e_ix + 1e-9) >= cmax[ix]]

        if near.size:
            sv = np.linalg.svd(Jf[near], compute_uv=False)
            cond[near] = sv[:, 0] / sv[:, -1]
    hard = np.flatnonzero(~easy)
    if hard.size:
        u[hard], rank[hard], cond[hard] = pinv_solve(J[hard], e[hard])
    return u, rank, cond
