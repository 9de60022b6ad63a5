"""The other schemes of the paper's Table 10 as pure functions of arrays (SPEC section 7).

The paper (Arif et al., IEEE Access) compares SPJASM in words with the classic
remedies for large rotations about the optical axis. These are those remedies,
written like :mod:`spjctl.laws`: stateless, float64, camera twist order
(vx, vy, vz, wx, wy, wz), and every law ends in a joint-velocity command with
the same pseudo-inverse (:func:`spjctl.laws.pinv_solve`), the same gain
(constant or (24)) and the same :class:`spjctl.laws.LawOutput`:

- :func:`pbvs`: position-based VS, Chaumette & Hutchinson, "Visual servo
  control, Part I: Basic approaches", IEEE RAM 13(4), 2006 (paper ref. [3]).
- :func:`ibvs_2half`: 2 1/2 D visual servoing, Malis, Chaumette & Boudet,
  "2 1/2 D visual servoing", IEEE T-RA 15(2), 1999 (paper ref. [18]).
- :func:`ibvs_partitioned`: XY/Z-partitioned IBVS, Corke & Hutchinson, "A new
  partitioned approach to image-based visual servo control", IEEE T-RA 17(4),
  2001 (paper ref. [19]).
- :func:`ibvs_cylindrical`: IBVS in cylindrical (polar) image coordinates,
  Iwatsuki & Okiyama, "A new formulation of visual servoing based on
  cylindrical coordinate system", IEEE T-RO 21(2), 2005, and their 2002
  ICRA paper (paper refs. [22], [23]).
- :func:`hybrid_switch`: the switching rule of Gans & Hutchinson, "Stable
  visual servoing through hybrid switched-system control", IEEE T-RO 23(3),
  2007 (paper ref. [20]); the two laws it switches between are :func:`pbvs`
  and :func:`spjctl.laws.jpc_current`.

AWPMJ (the paper's ref. [28]) is not defined in the paper and is not here.

Pose-based features use the rotation cdRc of cdMc = cdMo . cMo^-1 (the current
camera in the desired camera frame). The interaction matrix of theta-u of cdRc
is the inverse right Jacobian of SO(3), L_thetau = I + (theta/2)[u]x +
(1 - sinc(theta)/sinc^2(theta/2)) [u]x^2 (ViSP's vpFeatureThetaU for cdRc; the
sign of the [u]x term is the cdRc one, checked by finite differences in
tests/test_laws_classic.py; SPEC section 7 prints the cRcd sign).
"""

from __future__ import annotations

import math

import numpy as np

from spjctl.laws import PINV_RCOND, Gain, LawOutput, _gain, interaction_matrix, pinv_solve

Array = np.ndarray

TWO_PI = 2.0 * math.pi


def wrap_angle(a: float) -> float:
    """a wrapped to (-pi, pi] (an error of exactly -pi becomes +pi)."""
    return a - TWO_PI * math.ceil((a - math.pi) / TWO_PI)


# ---------------------------------------------------------------------------------------------
# theta-u


def theta_u(R: Array) -> Array:
    """Angle-axis vector theta*u of a rotation matrix, theta in [0, pi].

    Away from pi, u comes from the skew part (R - R^T)/2 = sin(theta)[u]x; near pi
    (cos theta < -0.5) from the symmetric part (R + R^T)/2 - cos(theta) I =
    (1 - cos theta) u u^T, which keeps full precision where sin(theta) -> 0. At
    exactly pi the two signs of u are the same rotation; u's sign follows the
    skew part's round-off, +u (largest component positive) when it is exactly
    zero: deterministic for given input bits.
    """
    w = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = float(np.linalg.norm(w))
    c = 0.5 * (float(R[0, 0] + R[1, 1] + R[2, 2]) - 1.0)
    theta = math.atan2(s, c)
    if c >= -0.5:
        # theta / sin(theta) -> 1 at 0 (exact 0 for R = I)
        return w * (theta / s) if s > 0.0 else w
    B = 0.5 * (R + R.T) - c * np.eye(3)
    k = int(np.argmax(np.diag(B)))
    u = B[:, k] / math.sqrt(B[k, k] * (1.0 - c))
    if float(u @ w) < 0.0:
        u = -u
    return theta * u


def L_theta_u(tu: Array) -> Array:
    """Interaction matrix (3x3) of theta-u of cdRc w.r.t. the camera's angular velocity.

    L = I + (theta/2)[u]x + (1 - sinc(theta) / sinc^2(theta/2)) [u]x^2 (Chaumette &
    Hutchinson 2006; ViSP vpFeatureThetaU, cdRc); I at theta = 0.
    """
    theta = float(np.linalg.norm(tu))
    if theta == 0.0:
        return np.eye(3)
    u = tu / theta
    ux = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
    sinc = math.sin(theta) / theta
    sinc_half = math.sin(0.5 * theta) / (0.5 * theta)
    return np.eye(3) + (0.5 * theta) * ux + (1.0 - sinc / (sinc_half * sinc_half)) * (ux @ ux)


def _solve(L_e: Array, e: Array, cVe: Array, eJe: Array, lam: Gain) -> LawOutput:
    """q_dot = -lambda (L_e cVe eJe)^+ e, the common ending of SPEC section 7."""
    J = L_e @ cVe @ eJe
    u, rank, cond = pinv_solve(J, e)
    g = _gain(lam, e, u, 1.0)
    return LawOutput(-g * u, J, cond, rank, g)


# ---------------------------------------------------------------------------------------------
# PBVS


def pbvs_error(cdMc: Array) -> Array:
    """e = (cd t c, theta u(cd R c)): the camera centre and attitude in the desired frame."""
    return np.concatenate((cdMc[:3, 3], theta_u(cdMc[:3, :3])))


def pbvs_interaction(cdMc: Array, tu: Array) -> Array:
    """L_e = [[cdRc, 0], [0, L_thetau]]: d(cd t c)/dt = cdRc v, d(theta u)/dt = L_thetau w."""
    L = np.zeros((6, 6))
    L[:3, :3] = cdMc[:3, :3]
    L[3:, 3:] = L_theta_u(tu)
    return L


def pbvs(cdMc: Array, cVe: Array, eJe: Array, lam: Gain) -> LawOutput:
    """PBVS (Chaumette & Hutchinson 2006, eq. (24)-(26) there): q_dot = -lambda (L_e cVe eJe)^+ e.

    The camera centre obeys d(cd t c)/dt = -lambda cd t c: a straight line to the
    goal (exactly, when cVe eJe is invertible); the image is not controlled.
    """
    e = pbvs_error(cdMc)
    return _solve(pbvs_interaction(cdMc, e[3:]), e, cVe, eJe, lam)


# ---------------------------------------------------------------------------------------------
# 2 1/2 D


def image_centre(s: Array) -> Array:
    """Image (x, y) of the centre of a planar square: where the image diagonals 0-2 and 1-3 cross.

    A projective map keeps incidence, so this is the projection of the target origin,
    from the image alone (Malis et al. use an image point, not the pose).
    """
    p0, p1, p2, p3 = (np.asarray(s, dtype=float).reshape(-1, 2)[i] for i in range(4))
    d02, d13 = p2 - p0, p3 - p1
    A = np.array([[d02[0], -d13[0]], [d02[1], -d13[1]]])
    a, _ = np.linalg.solve(A, p1 - p0)
    return p0 + a * d02


def two_half_error(p: Array, Z: float, p_star: Array, Z_star: float, tu: Array) -> Array:
    """e = (x - x*, y - y*, log(Z/Z*), theta u(cdRc)) (Malis et al. 1999, eq. (18) there)."""
    return np.array([p[0] - p_star[0], p[1] - p_star[1], math.log(Z / Z_star), tu[0], tu[1], tu[2]])


def two_half_interaction(p: Array, Z: float, tu: Array) -> Array:
    """Rows: the point's L_s (3); d log Z = [0, 0, -1/Z, -y, x, 0]; theta-u: [0, L_thetau]."""
    x, y = float(p[0]), float(p[1])
    L = np.zeros((6, 6))
    L[:2] = interaction_matrix(np.array([[x, y]]), np.array([Z]))
    L[2] = (0.0, 0.0, -1.0 / Z, -y, x, 0.0)
    L[3:, 3:] = L_theta_u(tu)
    return L


def ibvs_2half(
    p: Array, Z: float, p_star: Array, Z_star: float, cdRc: Array, cVe: Array, eJe: Array, lam: Gain
) -> LawOutput:
    """2 1/2 D visual servoing (Malis, Chaumette & Boudet 1999): image point, log depth ratio, theta u.

    Rotation is decoupled from the image point: a pure optical-axis rotation has e =
    (0, 0, 0, 0, 0, theta) and the command is a pure camera roll.
    """
    tu = theta_u(cdRc)
    e = two_half_error(p, Z, p_star, Z_star, tu)
    return _solve(two_half_interaction(p, Z, tu), e, cVe, eJe, lam)


# ---------------------------------------------------------------------------------------------
# XY/Z partitioned


def partitioned_features(s: Array) -> tuple[float, float]:
    """(theta_z, sigma): image angle of the diagonal from point 0 to point 2, sqrt of the polygon's area.

    Area by the shoelace formula over the points in order (absolute value).
    """
    P = np.asarray(s, dtype=float).reshape(-1, 2)
    theta_z = math.atan2(P[2, 1] - P[0, 1], P[2, 0] - P[0, 0])
    x, y = P[:, 0], P[:, 1]
    area = 0.5 * abs(float(x @ np.roll(y, -1) - y @ np.roll(x, -1)))
    return theta_z, math.sqrt(area)


def partitioned_interaction(s: Array, Z: Array) -> Array:
    """2x6 interaction rows of (theta_z, ln sigma), by the chain rule through the points' L_s.

    Not used by the law (Corke & Hutchinson use theta_z and sigma only through
    their decoupled gains); it documents and tests the signs: for a fronto-parallel
    target, d theta_z / d wz = -1 (a camera roll turns the image the other way) and
    d ln sigma / d vz = 1/Z (moving forward grows the image).
    """
    P = np.asarray(s, dtype=float).reshape(-1, 2)
    L = interaction_matrix(P, Z).reshape(-1, 2, 6)
    d = P[2] - P[0]
    n2 = float(d @ d)
    dL = L[2] - L[0]
    row_theta = (d[0] * dL[1] - d[1] * dL[0]) / n2
    # signed area A = 1/2 sum (x_i y_{i+1} - y_i x_{i+1}); d ln sigma = dA / (2A)
    x, y = P[:, 0], P[:, 1]
    A = 0.5 * float(x @ np.roll(y, -1) - y @ np.roll(x, -1))
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    Lxn, Lyn = np.roll(L[:, 0], -1, axis=0), np.roll(L[:, 1], -1, axis=0)
    dA = 0.5 * (L[:, 0].T @ yn + Lyn.T @ x - L[:, 1].T @ xn - Lxn.T @ y)
    return np.vstack((row_theta, dA / (2.0 * A)))


def _lsq_normal_form(A: Array, r: Array) -> tuple[Array, int, float]:
    """A^+ r as (A^T A)^+ (A^T r) = V diag(1/sigma^2) V^T (A^T r), with pinv_solve's SVD, rank and cond.

    The same number as ``pinv_solve(A, r)`` in exact arithmetic (A^+ = (A^T A)^+ A^T), but
    A^T r is formed first. Why: the residual r of the partitioned law is large (a
    rotation's radial image error lies outside L_xy's range) and cond(L_xy) ~ 1e3 for
    the paper's 9 cm target at 1 m, so applying U^T to r leaves eps x cond^2 x |r| of
    round-off in the weak (vx, wy) direction: 4e-12 m/s of spurious vx at a 140 deg pure
    rotation, where the true value is 0 by symmetry (A^T r = 1e-18). Formed as A^T r the
    symmetric sums cancel and the command is pure roll within 3e-13 (measured); in
    general states both forms agree within 1e-12 relative.
    """
    _, sv, Vt = np.linalg.svd(A, full_matrices=False)
    if sv.size == 0 or sv[0] == 0.0 or not math.isfinite(sv[0]):
        return np.zeros(A.shape[1]), 0, math.inf
    r_keep = int(np.count_nonzero(sv > PINV_RCOND * sv[0]))
    V = Vt[:r_keep]
    return ((V @ (A.T @ r)) / (sv[:r_keep] ** 2)) @ V, r_keep, float(sv[0] / sv[r_keep - 1])


def ibvs_partitioned(
    s: Array,
    Z: Array,
    s_star: Array,
    cVe: Array,
    eJe: Array,
    lam: Gain,
    k_wz: float = 1.0,
    k_vz: float = 1.0,
) -> LawOutput:
    """XY/Z-partitioned IBVS (Corke & Hutchinson 2001, eq. (9)-(12) there), then joints by (cVe eJe)^+.

    wz = k_wz lambda wrap(theta_z - theta_z*), vz = k_vz lambda ln(sigma*/sigma): a
    camera roll +wz turns the image by -wz, moving forward grows sigma, so both
    errors decay. The other four DoF: (vx, vy, wx, wy) = -L_xy^+ (lambda e +
    L_z (vz, wz)), L_xy and L_z the (vx, vy, wx, wy) and (vz, wz) columns of L_s.
    With an adaptive gain, lambda is evaluated on the unscaled joint command (the
    command at lambda = 1; the law is linear in lambda). ``cond``/``rank`` are
    the worse of the two pseudo-inverses (L_xy and cVe eJe).
    """
    e = (np.asarray(s, dtype=float) - np.asarray(s_star, dtype=float)).reshape(-1)
    L = interaction_matrix(s, Z)
    th, sg = partitioned_features(s)
    th_s, sg_s = partitioned_features(s_star)
    vz = k_vz * math.log(sg_s / sg)
    wz = k_wz * wrap_angle(th - th_s)
    L_xy = L[:, (0, 1, 3, 4)]
    L_z = L[:, (2, 5)]
    xy, rank_xy, cond_xy = _lsq_normal_form(L_xy, e + L_z @ np.array([vz, wz]))
    v_c = np.array([-xy[0], -xy[1], vz, -xy[2], -xy[3], wz])  # the camera twist at lambda = 1
    J = cVe @ eJe
    u, rank, cond = pinv_solve(J, v_c)
    g = _gain(lam, e, -u, 1.0)
    worst = (cond, rank) if cond >= cond_xy else (cond_xy, rank_xy)
    return LawOutput(g * u, J, worst[0], worst[1], g)


# ---------------------------------------------------------------------------------------------
# cylindrical / polar


def polar_features(s: Array) -> Array:
    """(k, 2) of (rho, phi) = (sqrt(x^2 + y^2), atan2(y, x)) about the principal point."""
    P = np.asarray(s, dtype=float).reshape(-1, 2)
    return np.column_stack((np.hypot(P[:, 0], P[:, 1]), np.arctan2(P[:, 1], P[:, 0])))


def polar_error(s: Array, s_star: Array) -> Array:
    """e = (rho - rho*, wrap(phi - phi*)) per point, flattened; phi errors in (-pi, pi]."""
    f, f_star = polar_features(s), polar_features(s_star)
    d = f - f_star
    d[:, 1] = [wrap_angle(a) for a in d[:, 1].tolist()]
    return d.reshape(-1)


def polar_interaction(s: Array, Z: Array) -> Array:
    """(2k, 6) rows L_rho, L_phi per point (Iwatsuki & Okiyama 2005, eq. (13) there):

    L_rho = [-c/Z, -s/Z, rho/Z, (1 + rho^2) s, -(1 + rho^2) c, 0],
    L_phi = [s/(rho Z), -c/(rho Z), 0, c/rho, s/rho, -1], c = cos phi, s = sin phi.
    """
    f = polar_features(s)
    rho, phi = f[:, 0], f[:, 1]
    c, sn = np.cos(phi), np.sin(phi)
    iz = 1.0 / np.asarray(Z, dtype=float)
    r2 = 1.0 + rho * rho
    k = rho.size
    L = np.zeros((k, 2, 6))
    L[:, 0, 0] = -c * iz
    L[:, 0, 1] = -sn * iz
    L[:, 0, 2] = rho * iz
    L[:, 0, 3] = r2 * sn
    L[:, 0, 4] = -r2 * c
    L[:, 1, 0] = sn * iz / rho
    L[:, 1, 1] = -c * iz / rho
    L[:, 1, 3] = c / rho
    L[:, 1, 4] = sn / rho
    L[:, 1, 5] = -1.0
    return L.reshape(2 * k, 6)


def ibvs_cylindrical(s: Array, Z: Array, s_star: Array, cVe: Array, eJe: Array, lam: Gain) -> LawOutput:
    """IBVS on polar point features (Iwatsuki & Okiyama 2002, 2005): q_dot = -lambda (L cVe eJe)^+ e.

    A pure optical-axis rotation is a pure phi error, which is a multiple of L's wz
    column: the command is a pure camera roll. The image origin is the principal
    point (the 2005 paper's shifted origin is not used).
    """
    return _solve(polar_interaction(s, Z), polar_error(s, s_star), cVe, eJe, lam)


# ---------------------------------------------------------------------------------------------
# switched IBVS / PBVS

HYBRID_PBVS = "pbvs"
HYBRID_IBVS = "ibvs"


def lyapunov(e: Array) -> float:
    """V = 1/2 |e|^2 (Gans & Hutchinson 2007, V_i and V_p)."""
    return 0.5 * float(e @ e)


def hybrid_switch(mode: str, V_i: float, V_p: float, V_ref: float, gamma: float) -> tuple[str, float, bool]:
    """Switching rule of the switched IBVS/PBVS law: (mode, new V_ref, switched).

    The running law keeps control while the *idle* law's Lyapunov function stays at or
    below gamma x V_ref, V_ref being the idle law's value at the last switch (or at the
    first step). When the running law drives it above, control goes to the other
    law and V_ref becomes the value of the law now idle (Gans & Hutchinson 2007,
    section IV: each law is stable on its own; the bound keeps the other's error
    from growing without limit, so features stay in view and the camera stays
    away from the PBVS/IBVS failure modes). gamma > 1.
    """
    if mode == HYBRID_PBVS and V_i > gamma * V_ref:
        return HYBRID_IBVS, V_p, True
    if mode == HYBRID_IBVS and V_p > gamma * V_ref:
        return HYBRID_PBVS, V_i, True
    return mode, V_ref, False
