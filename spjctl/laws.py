"""Control laws of the paper as pure functions of arrays.

Every function here is stateless and takes float64 NumPy arrays. Equation
numbers are the paper's (Arif et al., IEEE Access); semantics follow SPEC
section 2. Names use the paper's vocabulary: ``L_s`` (current interaction
matrix), ``L_star`` (desired), ``cVe`` (end-effector to camera twist transform),
``eJe`` (manipulator Jacobian in the end-effector frame), ``J_p`` (part
Jacobian), ``J_sm`` / ``J_sp`` (mean / switched-part task Jacobians).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from operator import truediv
from typing import NamedTuple

import numpy as np

from spjctl.geometry import inv_h, twist_transform

Array = np.ndarray

#: Singular values below this fraction of the largest are dropped (ViSP default).
PINV_RCOND = 1e-6

TWIST_AXES = ("vx", "vy", "vz", "wx", "wy", "wz")


class Pinv(NamedTuple):
    """Pseudo-inverse of J with its rank and condition number."""

    J_pinv: Array
    rank: int
    cond: float


def pinv(J: Array, rcond: float = PINV_RCOND) -> Pinv:
    """Moore-Penrose pseudo-inverse by SVD.

    Singular values below ``rcond`` x the largest are dropped. The condition
    number is the largest over the smallest *kept* singular value, so a
    rank-one J_sp reports 1 (SPEC section 2, as in the paper's tables).
    """
    U, sv, Vt = np.linalg.svd(J, full_matrices=False)
    if sv.size == 0 or sv[0] == 0.0 or not math.isfinite(sv[0]):
        return Pinv(np.zeros((J.shape[1], J.shape[0])), 0, math.inf)
    keep = sv > rcond * sv[0]
    r = int(np.count_nonzero(keep))
    J_pinv = (Vt[:r].T / sv[:r]) @ U[:, :r].T
    return Pinv(J_pinv, r, float(sv[0] / sv[r - 1]))


def pinv_solve(J: Array, e: Array, rcond: float = PINV_RCOND) -> tuple[Array, int, float]:
    """u = J^+ e with :func:`pinv`'s semantics (same SVD, same dropped values, same cond).

    Applied as ((e^T U) / sigma) V^T instead of forming J^+ first: the same
    algebra in two vector products instead of a matrix product, ~2.4 us cheaper
    per step (measured; results differ from ``pinv(J).J_pinv @ e`` in the last
    bits only, 2e-15 relative at the 140 deg start). Every law but MJP, which
    sums two pseudo-inverses, uses this.
    """
    U, sv, Vt = np.linalg.svd(J, full_matrices=False)
    if sv.size == 0 or sv[0] == 0.0 or not math.isfinite(sv[0]):
        return np.zeros(J.shape[1]), 0, math.inf
    keep = sv > rcond * sv[0]
    r = int(np.count_nonzero(keep))
    u = (e.dot(U[:, :r]) / sv[:r]).dot(Vt[:r])
    return u, r, float(sv[0] / sv[r - 1])


def interaction_matrix(s: Array, Z: Array) -> Array:
    """Point-feature interaction matrix L_s (3), stacked for k points -> (2k, 6).

    ``s`` is (k, 2) normalized image coordinates (x, y) = (X/Z, Y/Z), ``Z`` the
    k depths.
    """
    s = np.asarray(s, dtype=float).reshape(-1, 2)
    x, y = s[:, 0], s[:, 1]
    iz = 1.0 / np.asarray(Z, dtype=float)
    k = s.shape[0]
    L = np.empty((k, 2, 6))
    L[:, 0, 0] = -iz
    L[:, 0, 1] = 0.0
    L[:, 0, 2] = x * iz
    L[:, 0, 3] = x * y
    L[:, 0, 4] = -(1.0 + x * x)
    L[:, 0, 5] = y
    L[:, 1, 0] = 0.0
    L[:, 1, 1] = -iz
    L[:, 1, 2] = y * iz
    L[:, 1, 3] = 1.0 + y * y
    L[:, 1, 4] = -x * y
    L[:, 1, 5] = -x
    return L.reshape(2 * k, 6)


def feature_error(s: Array, s_star: Array) -> Array:
    """e = s - s* (1), flattened to (2k,)."""
    return (np.asarray(s, dtype=float) - np.asarray(s_star, dtype=float)).reshape(-1)


#: A gain is a constant or a pure function (e, u, factor) -> lambda, where u is the
#: unscaled command (J^+ e) and the law's command is -factor * lambda * u.
Gain = float | Callable[[Array, Array, float], float]


class LawOutput(NamedTuple):
    """Joint-velocity command of one law with the task Jacobian it used."""

    qdot: Array
    J: Array
    cond: float
    rank: int
    lam: float
    tie_break: bool = False


def _gain(gain: Gain, e: Array, u: Array, factor: float) -> float:
    return float(gain(e, u, factor)) if callable(gain) else float(gain)


def _solve(J: Array, e: Array, factor: float, gain: Gain) -> LawOutput:
    u, rank, cond = pinv_solve(J, e)
    lam = _gain(gain, e, u, factor)
    return LawOutput(-(factor * lam) * u, J, cond, rank, lam)


def jpc_current(e: Array, L_s: Array, cVe: Array, eJe: Array, lam: Gain) -> LawOutput:
    """IBVS with current features: q_dot = -lambda (L_s cVe eJe)^+ e (12)."""
    return _solve(L_s @ cVe @ eJe, e, 1.0, lam)


def jpc_desired(e: Array, L_star: Array, cVe: Array, eJe: Array, lam: Gain) -> LawOutput:
    """IBVS with desired features: q_dot = -lambda (L_s* cVe eJe)^+ e."""
    return _solve(L_star @ cVe @ eJe, e, 1.0, lam)


def mean_jacobian(L_s: Array, L_star: Array, cVe: Array, eJe: Array) -> Array:
    """J_sm = (L_s + L_s*) cVe eJe (13)-(15), (18)."""
    return (L_s + L_star) @ cVe @ eJe


def esm(e: Array, L_s: Array, L_star: Array, cVe: Array, eJe: Array, lam: Gain) -> LawOutput:
    """ESM / PMJ: q_dot = -2 lambda J_sm^+ e (15).

    Identical to ViSP's MEAN interaction: -lambda ((L_s + L_s*)/2 cVe eJe)^+ e.
    """
    return _solve(mean_jacobian(L_s, L_star, cVe, eJe), e, 2.0, lam)


def mjp(e: Array, L_s: Array, L_star: Array, cVe: Array, eJe: Array, lam: Gain) -> LawOutput:
    """Mean of the pseudo-inverses (5): q_dot = -lambda/2 ((L_s cVe eJe)^+ + (L_s* cVe eJe)^+) e.

    The reported condition number is the worse of the two Jacobians'.
    """
    Jc = L_s @ cVe @ eJe
    Jd = L_star @ cVe @ eJe
    pc, pd = pinv(Jc), pinv(Jd)
    u = (pc.J_pinv + pd.J_pinv) @ e
    g = _gain(lam, e, u, 0.5)
    worst = pc if pc.cond >= pd.cond else pd
    return LawOutput(-(0.5 * g) * u, Jc if worst is pc else Jd, worst.cond, worst.rank, g)


def mesm(
    e: Array, L_s: Array, L_star: Array, T: Array, cVe: Array, eJe: Array, lam: Gain
) -> LawOutput:
    """Modified ESM (8), (9), (16): q_dot = -2 lambda ((L_s + L_s* T^-1) cVe eJe)^+ e.

    ``T`` is the 6x6 twist transform [[R, [t]x R], [0, R]] built from the
    rotation R and translation t from the desired to the current camera frame
    (see :func:`mesm_T`). With T = I this is exactly :func:`esm`.
    """
    J = (L_s + L_star @ np.linalg.inv(T)) @ cVe @ eJe
    return _solve(J, e, 2.0, lam)


def part_jacobian(n_joints: int, entries: list[tuple[int, int, float]]) -> Array:
    """Directly defined part Jacobian J_p (19)-(20), shape (6, n).

    ``entries`` lists (joint index, twist axis index, sensitivity): the general
    form (20) puts a, b, c, gamma, beta, alpha on the diagonal of a 6-DoF arm;
    the paper's roll-first mode uses one entry alpha that maps the roll joint
    (joint 6 of the Viper850, joint 7 of the Jaco-2) to the end-effector's wz.
    Raising a sensitivity lowers that joint's speed (Table 2).
    """
    J_p = np.zeros((6, n_joints))
    for joint, axis, value in entries:
        J_p[axis, joint] = value
    return J_p


def switched_part_jacobian(L_s: Array, L_star: Array, cVe: Array, J_p: Array) -> Array:
    """J_sp = (L_s + L_s*) cVe J_p (21)."""
    return (L_s + L_star) @ cVe @ J_p


def spj(
    e: Array,
    L_s: Array,
    L_star: Array,
    cVe: Array,
    J_p: Array,
    lam: Gain,
    tie_kappa: float = 0.0,
    tie_joint: int = -1,
    tie: Callable[[float, float, float], float | None] | None = None,
) -> LawOutput:
    """Roll-first command of SPJESM/SPJASM: q_dot = -2 lambda J_sp^+ e (25)-(26), sigma = 2.

    Tie break (spjctl's addition, SPEC section 2; spjctl.tiebreak): at exactly
    180 deg the symmetric error is orthogonal to the roll column a of J_sp
    (a.e = 0) and the law commands round-off. ``tie(a.e, |a|, |e|)`` decides
    whether this is a tie and returns the joint direction (+1/-1) to take, or
    None; when it returns a direction and ``tie_kappa`` > 0, the unscaled roll
    command is replaced by the floor kappa |e| / |a| that way.
    """
    J = switched_part_jacobian(L_s, L_star, cVe, J_p)
    u, rank, cond = pinv_solve(J, e)
    # A joint outside J_p's support has a zero column, so J^+ has a zero row there; LAPACK's
    # SVD can leave ~1e-17 in it (measured on a Jaco-2 state): keep those joints exactly still.
    u[~J.any(axis=0)] = 0.0
    tie_hit = False
    if tie_kappa > 0.0 and tie_joint >= 0 and tie is not None:
        a = J[:, tie_joint]
        na, ne = float(np.linalg.norm(a)), float(np.linalg.norm(e))
        d = tie(float(a @ e), na, ne) if na > 0.0 and ne > 0.0 else None
        if d is not None:
            u = np.zeros_like(u)
            u[tie_joint] = -d * tie_kappa * ne / na
            tie_hit = True
    lam_v = _gain(lam, e, u, 2.0)
    return LawOutput(-(2.0 * lam_v) * u, J, cond, rank, lam_v, tie_hit)


def adaptive_gain(x: float, lam0: float, lam_inf: float, slope0: float) -> float:
    """Adaptive gain (24): lambda(x) = (l0 - linf) exp(-l0' x / (l0 - linf)) + linf.

    ``lam0`` is the gain at x = 0, ``lam_inf`` at x -> inf, ``slope0`` the
    slope magnitude at 0: the paper's "adp gain (lambda0, lambda_inf, lambda'0)".
    """
    d = lam0 - lam_inf
    if d == 0.0:
        return lam0
    return d * math.exp(-slope0 * x / d) + lam_inf


def saturate(qdot: Array, qdot_max: Array) -> Array:
    """Scale the whole vector so every |q_dot_i| <= qdot_max_i (direction kept).

    This is what ViSP's vpSimulatorViper850 (and a well-behaved arm) applies.
    """
    # max |q_dot_i| / qdot_max_i on Python floats (cheaper than three ufuncs on 6 numbers); the
    # division, where it happens, is NumPy's (the same IEEE quotient per entry as before).
    ml = qdot_max.tolist() if type(qdot_max) is np.ndarray and qdot_max.ndim == 1 else None
    if type(qdot) is np.ndarray and ml is not None and qdot.shape == qdot_max.shape and min(ml) > 0.0:
        ratios = [abs(a) / m for a, m in zip(qdot.tolist(), ml, strict=True)]
        ratio = max(ratios)
        if math.isnan(sum(ratios)):  # np.max propagates NaN: passes through unchanged
            return qdot
    else:  # other shapes, a zero limit (NumPy's x / 0 = inf)
        ratio = np.max(np.abs(qdot) / qdot_max)
    if not ratio > 1.0:  # also passes NaN through unchanged for the caller to catch
        return qdot
    return qdot / ratio


def saturation_limits(qdot_max: Array) -> list[float] | None:
    """qdot_max as floats for :func:`saturate_floats`, None when it cannot take them (not one
    finite positive value per joint): :func:`saturate` then decides."""
    a = np.asarray(qdot_max)
    if a.ndim != 1 or a.dtype != np.float64:
        return None
    ml = a.tolist()
    return ml if all(0.0 < m < math.inf for m in ml) else None


def saturate_floats(qdot: Array, ql: list[float], ml: list[float]) -> Array:
    """:func:`saturate` of a finite float64 command ``qdot`` given also as its floats ``ql``, with
    limits from :func:`saturation_limits` (same length): the same ratio and quotient, without
    the checks that these preconditions make needless (the loop's hot path)."""
    ratio = max(map(truediv, map(abs, ql), ml))  # = max(|a| / m): the same IEEE quotients
    if not ratio > 1.0:
        return qdot
    return qdot / ratio


def mesm_T(cdMo: Array, cMo: Array) -> Array:
    """T of MESM (16) from the pose estimate: twist transform of cMcd = cMo cdMo^-1.

    R, t are the rotation and translation from the desired to the current
    camera frame. T = I when the current pose equals the desired one.
    """
    return twist_transform(cMo @ inv_h(cdMo))
