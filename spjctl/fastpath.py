"""Fast path of the control step: the same numbers as :mod:`spjctl.laws`, a fraction of the time.

:class:`FastStep` is what :meth:`spjctl.controller.Controller.step` runs when
``controller.fast_path`` is true (the default). It computes exactly what the
reference composition of :mod:`spjctl.laws` computes; the reference stays the
readable definition and the oracle of ``tests/test_fastpath.py``.

Where the time goes in the reference (a 4-point, 6-DoF step, ~65-85 us here)
and what this module does instead:

- The interaction matrices L_s (3) and L_s + L_s* (13)-(15) are built with a
  dozen NumPy slice assignments (~0.3 us each). Here they are built as Python
  floats with the *same* IEEE operations in the same order (1/Z, x*iz, -(1+x^2),
  ...), so every entry is bit-identical, then turned into one array.
- ``np.linalg.svd`` spends half of its ~13 us in the Python wrapper (type
  checks, ``errstate``, ``astype``). Here the LAPACK gufunc behind it
  (``_umath_linalg.svd_s``, divide-and-conquer ``dgesdd``) is called directly:
  bit-identical U, S, V^T (tested), ~7 us. Non-convergence, which the wrapper
  reports through ``errstate``, is detected from non-finite singular values and
  raised as the same ``LinAlgError``. An SVD is the cheapest *exact* choice: the
  pseudo-inverse must drop singular values under 1e-6 x the largest and report
  sigma_max / sigma_min_kept (SPEC section 2). Measured on ESM's J_sm at 140-179.9
  deg (cond 5e3-1.3e5; ``spjctl bench --only pinv``): the eigen-decomposition of
  J^T J is off by 5e-8 relative (it squares the condition number), the normal
  equations by 4e-9, Householder QR by 1.6e-13 against the SVD and is slower
  through NumPy; every SVD variant is within 2e-13 of the exact rational answer.
- The task Jacobian is formed exactly as the reference does, ((L+L*) cVe) eJe
  (``ndarray.dot`` is the same BLAS dgemm as ``@``, tested bit-identical), and
  the pseudo-inverse exactly as ``laws.pinv`` does, (V / sigma) U^T, then
  applied to e. Reordering either (V ((U^T e) / sigma), a cached cVe eJe) saves
  under 1 us and changes the last bits (2e-15 relative measured), which cond(J)
  can amplify along a trajectory; bit-identity keeps "equal to the reference"
  true on every state, however ill-conditioned. Constant products that the
  reference evaluates the same way every step (L* cVe for JPC-desired and MJP,
  inv_h(cdMo) for MESM) are cached.
- Roll-first mode (25)-(26) in closed form: J_p has one non-zero column j, so
  J_sp = (L+L*) cVe J_p has one non-zero column a = (L+L*) w with the constant
  w = cVe J_p[:, j]. Its SVD is sigma_1 = |a| (the other singular values are 0,
  below the 1e-6 threshold), so J_sp^+ e = (a.e / |a|^2) on joint j, rank 1,
  cond 1 (SPEC: "J_sp in RFM reports 1"). No matrix is built at all. The result
  equals the SVD reference within a few ulps (cond 1: nothing is amplified).
- The adaptive gain (24) reads |u|_inf from a Python list instead of
  ``np.max(np.abs(u))`` (2.5 us of ufunc overhead for 6 numbers).

Everything else (switching signal sigma, tie break at 180 deg, outputs) is the
reference's own logic, on the controller's own state, so replaying a log
recorded with either path through the same path is bit-exact.
"""

from __future__ import annotations

import math
import struct
from typing import Protocol

import numpy as np
from numpy.linalg import LinAlgError

from spjctl import laws
from spjctl.config import ControllerConfig
from spjctl.geometry import inv_h, roll_error, twist_transform
from spjctl.step import SIGMA_FULL, SIGMA_RFM, ControlOutput

Array = np.ndarray
#: float64's dtype: a float64 array's dtype is this object (an identity test is ~2x cheaper than ==; an
#: equal dtype that is not it takes the converting path, which gives the same numbers).
_F64 = np.dtype(np.float64)

try:  # the gufunc np.linalg.svd(a, full_matrices=False) calls (NumPy >= 1.25 and 2.x)
    from numpy.linalg import _umath_linalg

    _SVD_S = _umath_linalg.svd_s
    _INV = _umath_linalg.inv
except (ImportError, AttributeError):  # pragma: no cover - older/other NumPy: the public wrapper
    _INV = None

    def _SVD_S(a: Array) -> tuple[Array, Array, Array]:
        return np.linalg.svd(a, full_matrices=False)


def _inv(T: Array) -> Array:
    """np.linalg.inv through its gufunc (same bits); singular T gives inf/nan, not an error."""
    return _INV(T) if _INV is not None else np.linalg.inv(T)


def svd_reduced(J: Array) -> tuple[Array, Array, Array]:
    """(U, sigma, V^T) of J, bit-identical to ``np.linalg.svd(J, full_matrices=False)``.

    Non-finite input raises ``LinAlgError`` *before* LAPACK sees it: with an
    Inf entry ``dgesdd`` does not return (measured: ``np.linalg.svd`` of an 8x6
    matrix with one Inf hangs), and NaN gives the wrapper's "SVD did not converge".
    """
    # Sum of the entries as one BLAS dot (cheaper than J.sum()'s reduction): Inf/NaN propagate.
    if not math.isfinite(J.reshape(-1).dot(_ones(J.size))):
        raise LinAlgError("SVD did not converge (non-finite task Jacobian)")
    U, sv, Vt = _SVD_S(J)
    return U, sv, Vt


_ONES: dict[int, Array] = {}
_EYE3 = np.eye(3)


def _ones(n: int) -> Array:
    v = _ONES.get(n)
    if v is None:
        v = _ONES[n] = np.ones(n)
    return v


def _svd_rank(J: Array, rcond: float) -> tuple[Array, Array, Array, int, float] | None:
    """(U, sigma, V^T, rank, cond) with :func:`spjctl.laws.pinv`'s rule (drop sigma <= rcond x
    sigma_max, cond from the smallest kept); None for J = 0."""
    U, sv, Vt = svd_reduced(J)
    svl = sv.tolist()
    s0 = svl[0]
    if not math.isfinite(s0):
        raise LinAlgError("SVD did not converge")
    if s0 == 0.0:
        return None
    tol = rcond * s0
    r = len(svl) if svl[-1] > tol else sum(1 for v in svl if v > tol)  # sorted descending
    return U, sv, Vt, r, s0 / svl[r - 1]


def pinv_matrix(J: Array, rcond: float = laws.PINV_RCOND) -> tuple[Array, int, float]:
    """(J^+, rank, cond) with :func:`spjctl.laws.pinv`'s semantics and bits."""
    d = _svd_rank(J, rcond)
    if d is None:
        return np.zeros((J.shape[1], J.shape[0])), 0, math.inf
    U, sv, Vt, r, cond = d
    if r == sv.size:  # full rank, the usual case: no slicing
        return (Vt.T / sv).dot(U.T), r, cond
    return (Vt[:r].T / sv[:r]).dot(U[:, :r].T), r, cond  # the same slices as laws.pinv


def pinv_solve(J: Array, e: Array, rcond: float = laws.PINV_RCOND) -> tuple[Array, int, float]:
    """(J^+ e, rank, cond), bit-identical to :func:`spjctl.laws.pinv_solve`."""
    d = _svd_rank(J, rcond)
    if d is None:
        return np.zeros(J.shape[1]), 0, math.inf
    U, sv, Vt, r, cond = d
    if r == sv.size:
        return (e.dot(U) / sv).dot(Vt), r, cond
    return (e.dot(U[:, :r]) / sv[:r]).dot(Vt[:r]), r, cond


def interaction_rows(sl: list[float], zl: list[float]) -> list[float]:
    """L_s (3) as a flat row-major list of floats, bit-identical to ``laws.interaction_matrix``."""
    out: list[float] = []
    for i, z in enumerate(zl):
        x, y = sl[2 * i], sl[2 * i + 1]
        iz = 1.0 / z
        xy = x * y
        out += (-iz, 0.0, x * iz, xy, -(1.0 + x * x), y, 0.0, -iz, y * iz, 1.0 + y * y, -x * y, -x)
    return out


def mean_rows_pts(sl: list[float], zl: list[float], pts: list[tuple[float, ...]]) -> list[float]:
    """:func:`mean_rows` with L_s*'s entries pre-split per point (see FastStep); same bits.

    L_s* has exact zeros at (x, vy) and (y, vx) and the same -1/Z* at (x, vx) and
    (y, vy), so those two sums are 0.0 and one shared value.
    """
    out: list[float] = []
    it = iter(sl)
    for (l0, l2, l3, l4, l5, l8, l9, l10, l11), x, y, z in zip(pts, it, it, zl, strict=True):
        iz = 1.0 / z
        d = -iz + l0
        out += (d, 0.0, x * iz + l2, x * y + l3, -(1.0 + x * x) + l4, y + l5,
                0.0, d, y * iz + l8, (1.0 + y * y) + l9, -x * y + l10, -x + l11)
    return out


def mean_rows(sl: list[float], zl: list[float], ls: list[float]) -> list[float]:
    """L_s + L_s* (13)-(15) as a flat list, bit-identical to ``interaction_matrix(s, Z) + L_star``.

    ``ls`` is L_s* flattened. Each entry is the reference's L_s entry (same
    operations) plus the L_s* entry, one rounding each, as NumPy does.
    """
    out: list[float] = []
    for i, z in enumerate(zl):
        x, y = sl[2 * i], sl[2 * i + 1]
        iz = 1.0 / z
        b = 12 * i
        out += (
            -iz + ls[b],
            0.0 + ls[b + 1],
            x * iz + ls[b + 2],
            x * y + ls[b + 3],
            -(1.0 + x * x) + ls[b + 4],
            y + ls[b + 5],
            0.0 + ls[b + 6],
            -iz + ls[b + 7],
            y * iz + ls[b + 8],
            (1.0 + y * y) + ls[b + 9],
            -x * y + ls[b + 10],
            -x + ls[b + 11],
        )
    return out


#: Laws with a fast step here (the config's Literal of controller.law).
FAST_LAWS = frozenset({"spjasm", "spjesm", "esm", "mjp", "mesm", "jpc_current", "jpc_desired"})


class StepOwner(Protocol):
    """What the fast path needs from its owner (a :class:`spjctl.controller.Controller`).

    Received, not imported: the controller hands itself over and the fast path
    reads these constants and uses its switching state and rules.
    """

    cfg: ControllerConfig
    n_joints: int
    s_star: Array
    L_star: Array
    cVe: Array
    J_p: Array
    cdMo: Array
    tie_joint: int
    switching: bool
    sigma: int

    def _update_sigma(self, delta: float) -> int: ...

    def _tie(self, ae: float, na: float, ne: float, delta: float, cMo: Array | None, eJe: Array) -> float | None: ...

    def reference_step(self, s: Array, Z: Array, cMo: Array | None, eJe: Array) -> ControlOutput: ...


class FastStep:
    """Precomputed constants of one :class:`~spjctl.controller.Controller` and its fast ``step``.

    It reads and writes the controller's switching state (``ctrl.sigma``) and
    uses its switching and tie-direction rules, so the two paths can be swapped
    on the same controller.
    """

    def __init__(self, ctrl: StepOwner) -> None:
        self.ctrl = ctrl
        cfg = ctrl.cfg
        self.law = cfg.law
        self.n = ctrl.n_joints
        self.s_star = np.ascontiguousarray(ctrl.s_star, dtype=np.float64).reshape(-1)
        self.k = self.s_star.size // 2
        self.L_star = np.ascontiguousarray(ctrl.L_star)
        self.ls = self.L_star.reshape(-1).tolist()
        self.pts = self._split_lstar(self.ls)
        self._pack = struct.Struct(f"={12 * self.k}d").pack
        self.cVe = np.ascontiguousarray(ctrl.cVe)
        self.cVe5 = self.cVe[5].copy()
        # (L* cVe): the reference evaluates (L* @ cVe) @ eJe left to right, so caching the
        # left product gives the same bits (JPC-desired, MJP).
        self.LsVe = self.L_star.dot(self.cVe)
        self.J_p = np.ascontiguousarray(ctrl.J_p)
        self.cdMo = ctrl.cdMo
        self.cdMo_inv = inv_h(ctrl.cdMo)
        cdR = ctrl.cdMo[:3, :3]
        # delta = atan2(R[1,0], R[0,0]) of cdR cR^T; with cdR = I (cdMo = T(0, 0, Z*), the
        # usual target) that is atan2(cR[0,1], cR[0,0]) exactly (products by 1 and 0 are exact).
        self.cd_identity = cdR.shape == (3, 3) and bool((cdR == _EYE3).all())  # = np.array_equal(cdR, I)
        # Gain (24) parameters, read once instead of per step through pydantic models.
        g = cfg.gain
        self.gain_const = g.kind == "constant"
        self.lam = float(g.lam)
        self.lam0, self.lam_inf, self.slope0 = float(g.lam0), float(g.lam_inf), float(g.slope0)
        self.gain_input = g.input
        self.kappa = float(cfg.tie_break.kappa) if ctrl.tie_joint >= 0 else 0.0
        self.tie_joint = ctrl.tie_joint
        # Closed-form roll-first mode needs exactly one non-zero column of J_p.
        cols = np.flatnonzero((self.J_p != 0.0).any(axis=0))
        self.rfm_joint = int(cols[0]) if cols.size == 1 else -1
        if self.rfm_joint >= 0:
            w = self.cVe.dot(self.J_p[:, self.rfm_joint])
            self.w = w.tolist()
            # (L* w): the constant half of the roll column a = (L + L*) w.
            self.lsw = self.L_star.dot(w).tolist()
        self.switching = ctrl.switching
        # A law added to the controller but not here runs through the reference, unchanged.
        self.delegate = self.law not in FAST_LAWS

    # -- helpers -----------------------------------------------------------------------------

    @staticmethod
    def _split_lstar(ls: list[float]) -> list[tuple[float, ...]] | None:
        """Per-point L_s* entries for :func:`mean_rows_pts`, None if L_s* lacks its structure."""
        pts = []
        for b in range(0, len(ls), 12):
            L = ls[b : b + 12]
            # (0.0 + a zero of either sign is +0.0, as in the reference's sum.)
            if not (L[1] == 0.0 and L[6] == 0.0 and L[0] == L[7]):
                return None
            pts.append((L[0], L[2], L[3], L[4], L[5], L[8], L[9], L[10], L[11]))
        return pts

    def _mean(self, sl: list[float], zl: list[float]) -> Array:
        """L_s + L_s* as a (2k, 6) array, bit-identical to the reference."""
        rows = mean_rows_pts(sl, zl, self.pts) if self.pts is not None else mean_rows(sl, zl, self.ls)
        return self._array(rows)

    def _array(self, rows: list[float]) -> Array:
        """A (2k, 6) read-only array of the floats: struct-packed bytes are half the cost of np.array(list)."""
        return np.frombuffer(self._pack(*rows)).reshape(2 * self.k, 6)

    def _lam(self, err_inf: float, u_inf: float, factor: float) -> float:
        """The gain of :func:`spjctl.controller.make_gain`, from |e|_inf and |u|_inf."""
        if self.gain_const:
            return self.lam
        which = self.gain_input
        if which == "feature_error":
            x = err_inf
        elif which == "joint_command":
            x = u_inf
        else:  # ViSP: |J1^+ e|_inf with J1 = J / factor
            x = factor * u_inf
        return laws.adaptive_gain(x, self.lam0, self.lam_inf, self.slope0)

    def _delta(self, cMo: Array | None) -> float:
        if cMo is None:
            return math.nan
        if self.cd_identity:
            r10 = float(cMo[0, 1])
            if r10 != 0.0:  # an exact 0 could be -0 in the reference's BLAS sum: let it decide
                return math.atan2(r10, float(cMo[0, 0]))
        return roll_error(self.cdMo, cMo)

    def _full(self, J: Array, e: Array, err_inf: float, factor: float) -> tuple[Array, float, float, int]:
        """q_dot = -factor lambda J^+ e (the common form of (12), (15), (16))."""
        u, r, cond = pinv_solve(J, e)
        lam = self._lam(err_inf, max(map(abs, u.tolist())), factor)
        return u * (-(factor * lam)), lam, cond, r

    # -- the step --------------------------------------------------------------------------

    def step(self, s: Array, Z: Array, cMo: Array | None, eJe: Array) -> ControlOutput:
        """Same contract and results as the reference :meth:`Controller.step`."""
        ctrl = self.ctrl
        if self.delegate:
            return ctrl.reference_step(s, Z, cMo, eJe)
        # (a float64 array, what cameras give, is taken as it is: asarray would return it anyway)
        s_flat = (s if type(s) is np.ndarray and s.dtype is _F64 else np.asarray(s, dtype=np.float64)).reshape(-1)
        e = s_flat - self.s_star
        el = e.tolist()
        sl = s_flat.tolist()
        zl = (Z if type(Z) is np.ndarray and Z.dtype is _F64 else np.asarray(Z, dtype=np.float64)).tolist()
        err_norm = math.sqrt(e.dot(e))  # = np.linalg.norm(e) (sqrt of the same ddot)
        err_inf = max(map(abs, el))
        delta = self._delta(cMo)
        sigma = 0
        if self.switching:
            sigma = ctrl.sigma = ctrl._update_sigma(delta)
        tie = False
        law = self.law
        if sigma == SIGMA_RFM:
            if self.rfm_joint >= 0:
                return self._rfm(sl, zl, el, err_norm, err_inf, delta, cMo, eJe)
            J = self._mean(sl, zl).dot(self.cVe).dot(self.J_p)
            u, rank, cond = pinv_solve(J, e)
            if self.kappa > 0.0:
                a = J[:, self.tie_joint]
                na = float(np.linalg.norm(a))
                d = ctrl._tie(float(a @ e), na, err_norm, delta, cMo, eJe) if na > 0.0 and err_norm > 0.0 else None
                if d is not None:
                    u = np.zeros_like(u)
                    u[self.tie_joint] = -d * self.kappa * err_norm / na
                    tie = True
            lam = self._lam(err_inf, max(map(abs, u.tolist())), 2.0)
            qdot = u * (-(2.0 * lam))
        elif sigma == SIGMA_FULL or law == "esm":
            qdot, lam, cond, rank = self._full(self._mean(sl, zl).dot(self.cVe).dot(eJe), e, err_inf, 2.0)
        elif law == "jpc_desired":
            qdot, lam, cond, rank = self._full(self.LsVe.dot(eJe), e, err_inf, 1.0)
        elif law == "jpc_current":
            L = self._array(interaction_rows(sl, zl))
            qdot, lam, cond, rank = self._full(L.dot(self.cVe).dot(eJe), e, err_inf, 1.0)
        elif law == "mjp":
            L = self._array(interaction_rows(sl, zl))
            Pc, rc, cc = pinv_matrix(L.dot(self.cVe).dot(eJe))
            Pd, rd, cd = pinv_matrix(self.LsVe.dot(eJe))
            u = (Pc + Pd).dot(e)
            lam = self._lam(err_inf, max(map(abs, u.tolist())), 0.5)
            qdot = u * (-(0.5 * lam))
            cond, rank = (cc, rc) if cc >= cd else (cd, rd)
        elif law == "mesm":
            if cMo is None:
                raise ValueError("MESM needs a pose estimate (camera gave none)")
            # T of (16) as laws.mesm_T builds it, with inv_h(cdMo) cached (same bits).
            T = twist_transform(cMo @ self.cdMo_inv)
            L = self._array(interaction_rows(sl, zl))
            J = (L + self.L_star.dot(_inv(T))).dot(self.cVe).dot(eJe)
            qdot, lam, cond, rank = self._full(J, e, err_inf, 2.0)
        else:  # pragma: no cover - excluded by FAST_LAWS
            raise ValueError(f"unknown law {law}")
        return ControlOutput(qdot, sigma, lam, delta, err_norm, err_inf, cond, rank, tie)

    def _rfm(
        self,
        sl: list[float],
        zl: list[float],
        el: list[float],
        err_norm: float,
        err_inf: float,
        delta: float,
        cMo: Array | None,
        eJe: Array,
    ) -> ControlOutput:
        """Roll-first mode (25)-(26) in closed form: J_sp^+ e = (a.e / |a|^2) on joint j."""
        w0, w1, w2, w3, w4, w5 = self.w
        lsw = self.lsw
        ae = aa = 0.0
        for i, z in enumerate(zl):
            x, y = sl[2 * i], sl[2 * i + 1]
            iz = 1.0 / z
            xy = x * y
            # rows of L_s (3) times w, plus the constant L* w
            ax = lsw[2 * i] + (-iz * w0 + x * iz * w2 + xy * w3 - (1.0 + x * x) * w4 + y * w5)
            ay = lsw[2 * i + 1] + (-iz * w1 + y * iz * w2 + (1.0 + y * y) * w3 - xy * w4 - x * w5)
            ae += ax * el[2 * i] + ay * el[2 * i + 1]
            aa += ax * ax + ay * ay
        if not math.isfinite(aa):
            raise LinAlgError("SVD did not converge (non-finite task Jacobian)")
        qdot = np.zeros(self.n)
        j = self.rfm_joint
        tie = False
        if aa == 0.0:  # J_sp = 0: the reference's rank-0 pseudo-inverse (zero command)
            lam = self._lam(err_inf, 0.0, 2.0)
            return ControlOutput(qdot, SIGMA_RFM, lam, delta, err_norm, err_inf, math.inf, 0, False)
        uj = ae / aa
        if self.kappa > 0.0 and self.tie_joint == j:
            na = math.sqrt(aa)
            d = self.ctrl._tie(ae, na, err_norm, delta, cMo, eJe) if err_norm > 0.0 else None
            if d is not None:
                uj = -d * self.kappa * err_norm / na
                tie = True
        lam = self._lam(err_inf, abs(uj), 2.0)
        qdot[j] = -(2.0 * lam) * uj
        return ControlOutput(qdot, SIGMA_RFM, lam, delta, err_norm, err_inf, 1.0, 1, tie)
