"""The tie break of roll-first mode: which way to turn when the law cannot tell.

At exactly 180 deg about the optical axis the symmetric 4-point error is
orthogonal to J_sp's roll column a (a.e = 0, SPEC section 2): the law's own
roll command is round-off and only round-off would move the arm. A tilted
target at 180 deg is a tie of another kind: the rotation to the goal is pi
about an axis tilted from the optical axis, so both turns are equally long,
but a.e is not zero (the image is not symmetric) and the law picks a side from
the image alone, which may be the side where the roll joint runs out of range
(measured on the Viper850 under ViSP's simulator limits, +-184 deg: the law's
side fails for every tilt of +-5 and +-10 deg).

:class:`TieBreak` fires only at such ties:

1. *round-off tie*: |a.e| <= tol |a| |e| (the law's roll command is at
   round-off level; tol = 1e-12, against 4e-3..2e-2 for every start measured
   off the tie, including 179.5 deg and the tilted 180 deg starts); for a
   camera with a noise model (DriverInfo.feature_noise nu: the analytic
   camera's noise_px, the rendered camera's measured corner error) also
   |a.e| below 3 standard deviations of the noise along a, 3 |a| nu / sqrt(2k):
   such a command is noise, no direction (measured: the rendered camera at
   180 deg otherwise stays 2000 iterations in roll-first mode);
2. *goal tie*: |delta| within band_deg of 180 deg (both turns equally long to
   within band) and the law's own direction cannot reach the goal within the
   roll joint's limits while the other one can.

It then chooses the joint direction: the turn that reaches the goal within
the joint limits (minus margin_deg), preferring the shorter one; turns of equal
length within band_deg go the way that ends farther from the roll joint's
limits, then the configured direction. Where the goal ends in joint space is
found by damped least-squares inverse kinematics on the arm's model from the
current q with the roll joint turned that way (the arm's other joints move
too: with a tilted target the roll joint ends ~2 x tilt away from +-180 deg).
Without a model (or when IK does not converge) the roll joint alone is
predicted, q_j + turn / w. Once fired, the choice holds (latched) until the
law's own command turns the chosen way, so the push crosses the law's own
equilibrium and does not chatter at the band's edge.

3. *stall*: the law's roll command is below kappa |a| |e| and shrinking from
   one step to the next with |delta| still above epsilon (roll-first mode
   settling into a local minimum instead of handing over: the Gen3 at 140 deg
   stays in roll-first mode for the whole budget with kappa = 0); the push goes
   the way the law was turning. Next to a 180 deg tie the ratio grows (the law
   accelerates away from it), so off the ties this fires only at a stall.

The command when it fires is the floor kappa |e| / |a| on the roll joint
(laws.spj). Off the ties nothing changes: the law's own command is used, so
counts with kappa = 0 and with the default are identical there.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

import numpy as np

from spjctl import native
from spjctl.config import TieBreakConfig
from spjctl.geometry import inv_h
from spjctl.kinematics import DHChain

Array = np.ndarray
#: (smallest distance of any joint to its limits, the roll joint's) at the goal, rad; None = unknown.
Room = tuple[float, float] | None


class ArmKinematics(Protocol):
    """A kinematic model: base-to-end-effector pose and end-effector Jacobian (spjctl.kinematics.DHChain)."""

    def fMe(self, q: Array) -> Array: ...

    def eJe(self, q: Array) -> Array: ...


def rotation_vector(R: Array) -> Array:
    """Axis x angle of a rotation matrix (the log map), robust near 0 and pi."""
    return np.array(_rotation_floats(R[:3, :3].tolist(), R))


def _rotation_floats(rows: list[list[float]], M: Array) -> tuple[float, float, float]:
    """:func:`rotation_vector` of the rotation block of ``M`` (3x3 or 4x4), whose rows (at least
    their first three entries) are ``rows``, as three floats."""
    (r00, r01, r02, *_), (r10, r11, r12, *_), (r20, r21, r22, *_) = rows[:3]
    # Python floats: the same IEEE operations as np.trace (r00 + r11 + r22, in this order) and
    # the elementwise NumPy forms, bit for bit, without NumPy's per-call overhead (IK hot loop).
    c = max(-1.0, min(1.0, (r00 + r11 + r22 - 1.0) / 2.0))
    angle = math.acos(c)
    v0, v1, v2 = r21 - r12, r02 - r20, r10 - r01
    if angle < 1e-7:
        return (0.5 * v0, 0.5 * v1, 0.5 * v2)
    if math.pi - angle < 1e-4:  # axis from the symmetric part: R = 2nn' - I near pi
        v = np.array((v0, v1, v2))
        B = (M[:3, :3] + np.eye(3)) / 2.0
        i = int(np.argmax(np.diag(B)))
        n = B[:, i] / math.sqrt(max(B[i, i], 1e-300))
        if n @ v < 0.0:
            n = -n
        a0, a1, a2 = (angle * n).tolist()
        return (a0, a1, a2)
    f = angle / (2.0 * math.sin(angle))
    return (f * v0, f * v1, f * v2)


try:  # the gufunc behind np.linalg.solve(a, b) for a 1-D b (NumPy >= 1.25 and 2.x): same bits
    from numpy.linalg import _umath_linalg

    _SOLVE1 = _umath_linalg.solve1
except (ImportError, AttributeError):  # pragma: no cover - other NumPy: the public function
    _SOLVE1 = None

#: The damping of the IK's least-squares step, lam^2 I (lam^2 = 1e-6), built once.
_DAMP = 1e-6 * np.eye(6)


def _solve(A: Array, b: Array) -> Array:
    """np.linalg.solve(A, b) for a (6, 6) A and a (6,) b, without its wrapper's ~5 us.

    The damped A = J J^T + 1e-6 I is never singular for a finite J; a non-finite result (a
    singular or non-finite A) goes through np.linalg.solve, which raises (singular, after the
    gufunc's RuntimeWarning) or returns NaN as before.
    """
    if _SOLVE1 is not None:
        x = _SOLVE1(A, b, signature="dd->d")
        if math.isfinite(x.dot(_ONES6)):
            return x
    return np.linalg.solve(A, b)


_ONES6 = np.ones(6)


def _compiled(model: ArmKinematics) -> bool:
    """A DH chain whose walk the compiled twin takes (spjctl.native: checked bit-identical to the
    Python walk at its first use in the process, then handed to DHChain.fMe_eJe; else off)."""
    return type(model) is DHChain and native.available()


def fused_fk(model: ArmKinematics) -> Callable[[Array], tuple[Array, Array]] | None:
    """q -> (fMe(q), eJe(q)) from one pass over the joints, None when the model has no such call.

    A DH chain's :meth:`DHChain.fMe_eJe` runs the compiled walk once :func:`_compiled` has been
    asked (the same numbers, 0.75 us instead of 14: the IK calls it ~10 times at an episode's
    first tie); a q the C call does not take (not n contiguous float64 numbers) goes the Python way.
    """
    return getattr(model, "fMe_eJe", None)


def ik(model: ArmKinematics, q0: Array, fMe_goal: Array, iterations: int = 200, tol: float = 1e-9) -> Array | None:
    """Joint vector near ``q0`` with fMe(q) = fMe_goal (damped least squares), None if it does not converge."""
    q = np.array(q0, dtype=np.float64)
    # fMe and eJe from one pass over the joints when the model has it (spjctl.kinematics chains:
    # the IK runs at the first tie of an episode, ~0.3 ms of its first step in Python).
    fused = fused_fk(model)
    for _ in range(iterations):
        if fused is not None:
            M, J = fused(q)
        else:
            M = model.fMe(q)
        dM = inv_h(M) @ fMe_goal  # goal in the end-effector frame
        rows = dM.tolist()
        # = np.concatenate([dM[:3, 3], rotation_vector(dM[:3, :3])]): the same floats, one array
        err = np.array((rows[0][3], rows[1][3], rows[2][3], *_rotation_floats(rows, dM)))
        if math.sqrt(err.dot(err)) < tol:  # = np.linalg.norm(err) (sqrt of the same dot)
            return q
        if fused is None:
            J = model.eJe(q)
        dq = J.T @ _solve(J @ J.T + _DAMP, err)
        step = max(map(abs, dq.tolist()))  # = np.max(np.abs(dq)) for finite dq (a NaN ends in None either way)
        if step > 0.2:  # keep each step in the linear range
            dq *= 0.2 / step
        q = q + dq
    return None


class TieBreak:
    """Tie detection and direction choice for one controller (state: the latched direction)."""

    def __init__(
        self,
        cfg: TieBreakConfig,
        joint: int,
        cdMo: Array,
        eMc: Array,
        cVe5: Array,
        kinematics: ArmKinematics | None = None,
        q_limits: tuple[Array, Array] | None = None,
        feature_noise: float | None = None,
        n_features: int = 8,
    ) -> None:
        self.cfg = cfg
        # A camera with a noise model (RMS |e|_2 of its noise, nu): a.e below 3 standard deviations of
        # its noise along a, 3 |a| nu / sqrt(2k), is no direction either (the rendered camera at 180 deg).
        self.noise = 3.0 * feature_noise / math.sqrt(n_features) if feature_noise else 0.0
        self.joint = joint
        self.cdMo_inv = inv_h(np.asarray(cdMo, dtype=np.float64))
        self.eMc = np.asarray(eMc, dtype=np.float64)
        self.cMe = inv_h(self.eMc)
        self.cVe5 = np.asarray(cVe5, dtype=np.float64)
        self.kinematics = kinematics
        if kinematics is not None and cfg.kappa > 0.0:
            _compiled(kinematics)  # the compiled twin's one-time check (~20 ms) in set-up, not at the first tie
        self.q_limits = q_limits
        self.band = math.radians(cfg.band_deg)
        self.margin = math.radians(cfg.margin_deg)
        self.q: Array | None = None  # joint state of the current step (Controller.step)
        self._sw = 1.0  # sign of the camera roll per roll-joint rate, (cVe eJe)[5, j]
        self._goal_memo: tuple[tuple[bytes, bytes], Array] | None = None  # (q, cMo) -> fMe* (_goal)
        self.reset()

    def reset(self) -> None:
        self.prev_ratio = math.inf  # |a.e| / (|a| |e|) of the previous call while below kappa, else inf
        self.latched: float | None = None  # joint direction while a push is on
        #: joint direction -> (turn, (any joint's, the roll joint's room at the goal) or None)
        self.choice: dict[float, tuple[float, Room]] | None = None

    # -- prediction ------------------------------------------------------------------------------

    def _turns(self, delta: float, sw: float) -> dict[float, float]:
        """Joint direction -> camera turn (rad) to the goal that way (delta grows with the camera's w_z)."""
        if not math.isfinite(delta):
            return {sw: math.pi, -sw: math.pi}
        short_cam = -1.0 if delta > 0.0 else 1.0
        return {short_cam * sw: abs(delta), -short_cam * sw: 2.0 * math.pi - abs(delta)}

    def _end_margin(self, d: float, turn: float, w: float, cMo: Array | None) -> Room:
        """(smallest distance of any joint to its limits, the roll joint's), in rad, at the goal's joint
        vector reached turning the roll joint in direction d (negative = outside); None without limits or q."""
        if self.q_limits is None or self.q is None:
            return None
        lo, hi = self.q_limits
        q = np.asarray(self.q, dtype=np.float64)
        seed = q.copy()
        seed[self.joint] += d * turn / max(abs(w), 1e-9)
        end = None
        if self.kinematics is not None and cMo is not None:
            end = ik(self.kinematics, seed, self._goal(q, cMo))
        if end is None:  # roll joint alone
            end = seed
        with np.errstate(invalid="ignore"):  # continuous joints: inf limits
            room = np.minimum(end - lo, hi - end)
        finite = room[np.isfinite(room)]
        return (float(np.min(finite)) if finite.size else math.inf), float(room[self.joint])

    def _goal(self, q: Array, cMo: Array) -> Array:
        """The goal pose of the end effector: fMc* = fMc cMo cdMo^-1, fMe* = fMc* cMe (the same for
        both directions of one choice: computed once)."""
        key = (q.tobytes(), np.asarray(cMo, dtype=np.float64).tobytes())
        if self._goal_memo is None or self._goal_memo[0] != key:
            assert self.kinematics is not None
            self._goal_memo = (key, self.kinematics.fMe(q) @ self.eMc @ cMo @ self.cdMo_inv @ self.cMe)
        return self._goal_memo[1]

    def _choose(self, delta: float, w: float, cMo: Array | None) -> dict[float, tuple[float, Room]]:
        sw = 1.0 if w >= 0.0 else -1.0
        self._goal_memo = None
        return {d: (turn, self._end_margin(d, turn, w, cMo)) for d, turn in self._turns(delta, sw).items()}

    def feasible(self, d: float) -> bool:
        assert self.choice is not None
        m = self.choice[d][1]
        return m is None or m[0] >= self.margin

    def direction(self) -> float:
        """The chosen joint direction (see the module docstring)."""
        assert self.choice is not None
        (d1, (t1, m1)), (d2, (t2, m2)) = sorted(self.choice.items(), key=lambda kv: kv[1][0])  # shorter first
        f1, f2 = self.feasible(d1), self.feasible(d2)
        if f1 != f2:
            return d1 if f1 else d2
        if t2 - t1 > self.band:
            return d1
        if m1 is not None and m2 is not None and m1[1] != m2[1]:  # farther from the roll joint's limits
            return d1 if m1[1] > m2[1] else d2
        return float(self.cfg.direction) * self._sw  # the configured camera roll direction

    # -- the decision ----------------------------------------------------------------------------

    def __call__(self, ae: float, na: float, ne: float, delta: float, cMo: Array | None, eJe: Array) -> float | None:
        """Joint direction of the floor command, or None: the law's own command stands."""
        if self.cfg.kappa <= 0.0 or not (na > 0.0 and ne > 0.0):
            return None
        if self.cfg.rule == "band":
            return self._band(ae, na, ne, delta, eJe)
        roundoff = abs(ae) <= self.cfg.tol * na * ne + self.noise * na
        law_dir = 0.0 if roundoff else (-1.0 if ae > 0.0 else 1.0)  # q_dot_j = -2 lambda a.e / |a|^2
        ratio = abs(ae) / (na * ne)
        # A stall: the law's roll command is small (ratio < kappa) and shrinking, i.e. roll-first mode
        # settles into a local minimum with |delta| still above epsilon (measured on the Gen3 at 140 deg:
        # with kappa = 0 it never leaves). Next to 180 deg the ratio grows instead (the law accelerates
        # away from the unstable tie), so this never fires there.
        stall = ratio < self.prev_ratio < self.cfg.kappa and not roundoff  # two steps below kappa, shrinking
        self.prev_ratio = ratio if ratio < self.cfg.kappa else math.inf
        if self.latched is not None:
            if law_dir == self.latched:  # the law turns the chosen way itself: release
                self.latched = None
                return None
            return self.latched
        goal_tie = math.isfinite(delta) and math.pi - abs(delta) <= self.band
        if stall and not goal_tie:  # push on the way the law was going (it shrinks |delta|)
            self.latched = law_dir
            return law_dir
        if not (roundoff or goal_tie):
            return None
        # The arm's roll rate per joint rate: only a choice reads it (most calls end above).
        w = float(self.cVe5 @ eJe[:, self.joint])
        self._sw = 1.0 if w >= 0.0 else -1.0
        if self.choice is None:
            self.choice = self._choose(delta, w, cMo)
        d = self.direction()
        if not roundoff and (law_dir == d or self.feasible(law_dir) or not self.feasible(d)):
            return None  # a definite law direction that can reach the goal (or nothing better): keep it
        self.latched = d
        return d

    def _band(self, ae: float, na: float, ne: float, delta: float, eJe: Array) -> float | None:
        """The rule before issue 13 (tie_break.rule "band"), for the replay of older logs."""
        if not abs(ae) < self.cfg.kappa * na * ne:
            return None
        w = float(self.cVe5 @ eJe[:, self.joint])
        sw = 1.0 if w >= 0.0 else -1.0
        if not math.isfinite(delta) or math.pi - abs(delta) <= self.band:
            return float(self.cfg.direction) * sw
        return (-1.0 if delta > 0.0 else 1.0) * sw
