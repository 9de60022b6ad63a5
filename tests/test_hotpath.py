"""The loop's hot-path shortcuts compute exactly (bit for bit) what their plain forms compute.

Issue 13.7 (a faster loop) keeps every iteration's joints and commands bit-identical: each
shortcut here is checked against the form it replaced, on states where the shortcut could go
wrong (signed zeros, NaN, the memo of a previous call, rotations near 0 and pi).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.models import get_model
from spjctl.geometry import rot_x, rot_y, rot_z
from spjctl.kinematics import DHChain, URDFChain
from spjctl.tiebreak import _solve, rotation_vector

MODELS = ["viper850", "jaco2", "gen3", "gen3-6dof"]


def _fresh(chain: DHChain | URDFChain) -> DHChain | URDFChain:
    """The same chain with an empty memo (a full walk every call)."""
    if isinstance(chain, DHChain):
        return DHChain(chain.rows, chain.base, chain.tool)
    return URDFChain(chain.joints, chain.base, chain.tool)


def _py(chain: DHChain | URDFChain):  # type: ignore[no-untyped-def]
    """The chain's walk on Python floats (the memo's home): a DH chain's compiled walk, in use
    once spjctl.native has checked it, would bypass it."""
    return chain.fMe_eJe_python if isinstance(chain, DHChain) else chain.fMe_eJe


def _bits(M: np.ndarray) -> bytes:
    return np.ascontiguousarray(M).tobytes()


def _sequence(n: int, q0: np.ndarray, rng: np.random.Generator) -> list[np.ndarray]:
    """Joint vectors where mostly the last joint moves (roll-first mode), with signed zeros and
    NaN in the last and in earlier joints, and jumps of every joint."""
    out = [q0.copy()]
    q = q0.copy()
    for k in range(120):
        q = q.copy()
        r = k % 6
        if r in (0, 1, 2):
            q[-1] += rng.normal() * 1e-3
        elif r == 3:
            q[rng.integers(0, n)] = rng.choice([0.0, -0.0])
        elif r == 4:
            q[-1] = -0.0 if math.copysign(1.0, q[-1]) > 0 else 0.0  # the same value, the other bits
        else:
            q = rng.uniform(-3.0, 3.0, n)
        out.append(q)
    zero = np.zeros(n)
    neg = np.full(n, -0.0)
    last_neg = zero.copy()
    last_neg[-1] = -0.0
    nan_last = zero.copy()
    nan_last[-1] = math.nan
    return [*out, zero, last_neg, zero, neg, zero, nan_last, nan_last, zero]


@pytest.mark.parametrize("name", MODELS)
def test_walk_resumed_at_the_last_joint_equals_a_full_walk(name: str) -> None:
    """The memo (the frame before the last joint) gives the full walk's floats bit for bit."""
    model = get_model(name)
    chain = _fresh(model.chain)
    seq = _sequence(chain.n, model.q0, np.random.default_rng(11))
    want = [tuple(map(_bits, _py(_fresh(chain))(q))) for q in seq]
    # Arrays one after the other, lists one after the other (their keys are made apart), then
    # both forms of each q in turn (the same q again: the memo of an identical q).
    for form in (lambda q: q, lambda q: q.tolist()):
        for q, w in zip(seq, want, strict=True):
            assert tuple(map(_bits, _py(chain)(form(q)))) == w, q
    for q, w in zip(seq, want, strict=True):
        assert tuple(map(_bits, _py(chain)(q))) == w
        assert tuple(map(_bits, _py(chain)(q.tolist()))) == w


def test_walk_memo_shared_by_threads() -> None:
    """Two threads walking one chain (the memo is replaced whole, never changed in place): every
    result equals a fresh chain's, however the walks interleave."""
    import threading

    model = get_model("viper850")
    chain = model.chain
    fresh = _fresh(chain)
    seqs = [_sequence(chain.n, model.q0 + k, np.random.default_rng(k)) for k in (1, 2)]
    want = [[_bits(J) for _, J in map(_py(fresh), seq)] for seq in seqs]
    bad: list[int] = []

    def run(i: int) -> None:
        for _ in range(20):
            for q, w in zip(seqs[i], want[i], strict=True):
                if _bits(_py(chain)(q)[1]) != w:
                    bad.append(i)

    threads = [threading.Thread(target=run, args=(i,)) for i in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not bad


def test_walk_of_bad_q_raises_as_without_the_memo() -> None:
    chain = get_model("viper850").chain
    q = get_model("viper850").q0
    _py(chain)(q)
    for bad in (q[:-1], np.append(q, 0.0)):  # wrong lengths: zip(strict) refuses, memo or not
        with pytest.raises(ValueError):
            _py(chain)(bad)
    with pytest.raises(TypeError):  # a (6, 1) q is not a joint vector; its bytes equal q's
        _py(chain)(q.reshape(-1, 1))


def test_eJe_array_is_an_ordinary_float64_array() -> None:
    """Built from packed bytes: C order, aligned (NumPy then uses BLAS on it, as before), writable."""
    for name in MODELS:
        model = get_model(name)
        for M, J in (model.chain.fMe_eJe(model.q0), _py(model.chain)(model.q0)):
            for A, shape in ((M, (4, 4)), (J, (6, model.chain.n))):
                assert A.shape == shape and A.dtype == np.float64
                assert A.flags.c_contiguous and A.flags.aligned and A.flags.writeable


def _rotation_vector_numpy(R: np.ndarray) -> np.ndarray:
    """rotation_vector as written on NumPy before the float form (the reference)."""
    c = max(-1.0, min(1.0, (float(np.trace(R)) - 1.0) / 2.0))
    angle = math.acos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-7:
        return 0.5 * v
    if math.pi - angle < 1e-4:
        B = (R + np.eye(3)) / 2.0
        i = int(np.argmax(np.diag(B)))
        n = B[:, i] / math.sqrt(max(B[i, i], 1e-300))
        if n @ v < 0.0:
            n = -n
        return angle * n
    return angle / (2.0 * math.sin(angle)) * v


def test_rotation_vector_floats_equal_the_numpy_form() -> None:
    rng = np.random.default_rng(5)
    Rs = [np.eye(3), rot_z(math.pi), rot_x(1e-9), rot_y(math.pi - 1e-6), rot_z(-math.pi + 1e-3)]
    for _ in range(400):
        a, b, c = rng.uniform(-math.pi, math.pi, 3)
        scale = rng.choice([1.0, 1e-5, 1e-9])
        Rs.append(rot_z(a * scale) @ rot_y(b * scale) @ rot_x(c * scale))
        Rs.append(rot_z(math.pi - abs(a) * 1e-5) @ rot_x(b * 1e-6))
    for R in Rs:
        assert _bits(rotation_vector(R)) == _bits(_rotation_vector_numpy(R))


def test_ik_solve_equals_numpy_solve() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        J = rng.normal(size=(6, rng.choice([6, 7])))
        A = J @ J.T + 1e-6 * np.eye(6)
        b = rng.normal(size=6)
        assert _bits(_solve(A, b)) == _bits(np.linalg.solve(A, b))
    # Singular (unreachable with the damping and a finite J): the same refusal as np.linalg.solve,
    # after the gufunc's RuntimeWarning; NaN in: NaN out, as np.linalg.solve gives.
    with pytest.raises(np.linalg.LinAlgError), pytest.warns(RuntimeWarning):
        _solve(np.zeros((6, 6)), np.ones(6))
    A = np.full((6, 6), math.nan)
    assert _bits(_solve(A, np.ones(6))) == _bits(np.linalg.solve(A, np.ones(6)))


def _pose_reference(solver, img: np.ndarray) -> np.ndarray | None:
    """PoseSolver.__call__ as written before the packed pose matrix and ndarray.take (the reference)."""
    import cv2

    from drivers.cameras import SQUARE_ORDER, _reprojection_px
    from spjctl.geometry import homogeneous

    uvl = img.tolist()
    if not math.isfinite(sum(u + v for u, v in uvl)):
        return None
    for flag in solver.order:
        try:
            if flag == cv2.SOLVEPNP_IPPE_SQUARE:
                ok, rvec, tvec = cv2.solvePnP(solver.obj_sq, img[SQUARE_ORDER], solver.K, None, flags=flag)
            else:
                ok, rvec, tvec = cv2.solvePnP(solver.obj, img, solver.K, None, flags=flag)
        except cv2.error:
            continue
        if not ok or not np.all(np.isfinite(rvec)) or not np.all(np.isfinite(tvec)):
            continue
        R, _ = cv2.Rodrigues(rvec)
        cMo = homogeneous(R, tvec.ravel())
        err = _reprojection_px(R.reshape(-1).tolist(), tvec.ravel().tolist(), solver.pts, uvl, solver.Kl)
        if err <= solver.max_reproj_px:
            return cMo
    return None


@pytest.mark.parametrize("method", ["ippe_square", "ippe", "sqpnp"])
def test_pose_solver_equals_its_former_form(method: str) -> None:
    """The pose estimate (IPPE_SQUARE's corner order by take, cMo packed from floats) has the
    former form's bits, on exact and noisy views around 180 deg and on views no solver explains."""
    from drivers.cameras import PoseSolver
    from spjctl.config import ScenarioConfig
    from spjctl.target import initial_pose, project, square_points

    pts = square_points(0.05)
    K = np.array([[868.0, 0.0, 320.0], [0.0, 868.0, 240.0], [0.0, 0.0, 1.0]])
    solver = PoseSolver(pts, K, None, method)
    cdMo = np.eye(4)
    cdMo[2, 3] = 0.5
    rng = np.random.default_rng(2)
    got_none = got_pose = 0
    for roll in (180.0, 179.9999, -179.5, 140.0, 90.0, 0.0):
        for tilt in (0.0, 5.0, -12.0):
            cMo = initial_pose(ScenarioConfig(roll_deg=roll, tilt_deg=tilt), cdMo)
            s, _ = project(cMo, pts)
            uv = s * (868.0, 868.0) + (320.0, 240.0)
            for noisy in (uv, uv + rng.normal(0.0, 0.5, uv.shape), uv + rng.normal(0.0, 40.0, uv.shape)):
                a, b = solver(noisy), _pose_reference(solver, noisy)
                assert (a is None) == (b is None)
                if a is not None:
                    got_pose += 1
                    assert _bits(a) == _bits(b) and a.flags.writeable and a.flags.c_contiguous
                else:
                    got_none += 1
    bad = np.array([[1.0, 2.0], [math.nan, 3.0], [4.0, 5.0], [6.0, 7.0]])
    assert solver(bad) is None and _pose_reference(solver, bad) is None
    assert got_pose > 0 and got_none > 0


def test_reprojection_floats_equal_the_numpy_form() -> None:
    """_reprojection_px (the pose check on floats) against the NumPy projection it replaced."""
    from drivers.cameras import _reprojection_px

    rng = np.random.default_rng(9)
    K = np.array([[868.0, 0.0, 320.0], [0.0, 860.0, 241.0], [0.0, 0.0, 1.0]])
    P = np.array([[-0.05, -0.05, 0.0], [0.05, -0.05, 0.0], [0.05, 0.05, 0.0], [-0.05, 0.05, 0.0]])
    for _ in range(300):
        R = rot_z(rng.uniform(-math.pi, math.pi)) @ rot_y(rng.uniform(-0.5, 0.5)) @ rot_x(rng.uniform(-0.5, 0.5))
        t = np.array([rng.normal() * 0.05, rng.normal() * 0.05, rng.uniform(-0.1, 1.0)])
        uv = rng.uniform(0.0, 640.0, (4, 2))
        Pc = P @ R.T + t
        if np.any(Pc[:, 2] <= 0.0):
            want = math.inf
        else:
            x, y = Pc[:, 0] / Pc[:, 2], Pc[:, 1] / Pc[:, 2]
            d2 = (K[0, 0] * x + K[0, 1] * y + K[0, 2] - uv[:, 0]) ** 2 + (K[1, 1] * y + K[1, 2] - uv[:, 1]) ** 2
            want = math.sqrt(float(np.max(d2)))
        got = _reprojection_px(R.reshape(-1).tolist(), t.tolist(), P.tolist(), uv.tolist(), K.tolist())
        assert got == pytest.approx(want, rel=1e-12)
    # NaN image points (PoseSolver refuses them before this check): the same NaN handling as the
    # builtin max() used before (max(worst, nan) keeps worst), so the check decides alike.
    def former(R9: list[float], t: list[float], uv: list[list[float]]) -> float:
        worst = 0.0
        for (px, py, pz), (u, v) in zip(P.tolist(), uv, strict=True):
            z = R9[6] * px + R9[7] * py + R9[8] * pz + t[2]
            x = (R9[0] * px + R9[1] * py + R9[2] * pz + t[0]) / z
            y = (R9[3] * px + R9[4] * py + R9[5] * pz + t[1]) / z
            du, dv = K[0, 0] * x + K[0, 1] * y + K[0, 2] - u, K[1, 1] * y + K[1, 2] - v
            worst = max(worst, du * du + dv * dv)
        return math.sqrt(worst)

    R9, t3 = np.eye(3).reshape(-1).tolist(), [0.0, 0.0, 0.5]
    for i in range(4):
        uv = np.full((4, 2), 300.0)
        uv[i, 1] = math.nan
        a = _reprojection_px(R9, t3, P.tolist(), uv.tolist(), K.tolist())
        b = former(R9, t3, uv.tolist())
        assert a == b or (math.isnan(a) and math.isnan(b))


def test_rotation_floats_of_a_4x4_pose_equal_rotation_vector_of_its_block() -> None:
    """The IK's error takes the log map from the rows of the 4x4 pose dM (the same floats as
    rotation_vector(dM[:3, :3]), near 0 and near pi too)."""
    from spjctl.tiebreak import _rotation_floats

    rng = np.random.default_rng(11)
    for i in range(600):
        a, b, c = rng.uniform(-math.pi, math.pi, 3)
        R = [rot_z(a) @ rot_y(b) @ rot_x(c), rot_z(a * 1e-9), rot_z(math.pi - abs(a) * 1e-5) @ rot_x(b * 1e-6),
             np.eye(3), rot_z(math.pi)][i % 5]
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = R, rng.normal(size=3)
        assert _bits(np.array(_rotation_floats(M.tolist(), M))) == _bits(_rotation_vector_numpy(R))


def _ik_numpy_error(model: object, q0: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
    """tiebreak.ik with its error as it was built before (np.concatenate of the array forms)."""
    from spjctl.geometry import inv_h
    from spjctl.tiebreak import _DAMP

    q = np.array(q0, dtype=np.float64)
    for _ in range(200):
        M, J = model.fMe_eJe(q)  # type: ignore[attr-defined]
        dM = inv_h(M) @ goal
        err = np.concatenate([dM[:3, 3], _rotation_vector_numpy(dM[:3, :3])])
        if np.linalg.norm(err) < 1e-9:
            return q
        dq = J.T @ np.linalg.solve(J @ J.T + _DAMP, err)
        step = float(np.max(np.abs(dq)))
        if step > 0.2:
            dq *= 0.2 / step
        q = q + dq
    return None


def test_ik_gives_the_numpy_forms_joint_vector() -> None:
    from drivers.models import viper850
    from spjctl.tiebreak import ik

    chain = viper850.CHAIN
    rng = np.random.default_rng(17)
    for i in range(30):
        q_goal = rng.uniform(-2.0, 2.0, 6)
        seed = q_goal + rng.normal(0.0, 0.4 if i % 3 else 2.5, 6)
        got, want = ik(chain, seed, chain.fMe(q_goal)), _ik_numpy_error(chain, seed, chain.fMe(q_goal))
        assert (got is None) == (want is None)
        if got is not None:
            assert _bits(got) == _bits(want)


def test_the_compiled_walks_constants_are_each_chains_own() -> None:
    """Each DH chain carries its own constants for the compiled walk (made with the chain): another
    chain with the same rows but another base or tool gets its own numbers, the Python walk's."""
    from drivers.models import jaco2, viper850
    from spjctl import native
    from spjctl.kinematics import DHChain
    from spjctl.tiebreak import fused_fk

    if not native.available():
        pytest.skip(f"the compiled twin is not in use here: {native.status()}")
    q = np.linspace(-1.0, 1.0, 6)
    base = np.eye(4)
    base[:3, 3] = [0.1, -0.2, 0.3]
    chains = (viper850.CHAIN, DHChain(viper850.CHAIN.rows, tool=viper850.CHAIN.tool),
              DHChain(viper850.CHAIN.rows, base, np.eye(4)))
    seen = []
    for chain in chains:
        f = fused_fk(chain)
        got = f(q)  # type: ignore[misc]
        for a, b in zip(got, chain.fMe_eJe_python(q), strict=True):
            assert _bits(a) == _bits(b)
        seen.append(_bits(got[0]))
    assert len(set(seen)) == 2  # the viper's own tool twice, then another base and tool
    f = fused_fk(jaco2.CHAIN)
    q7 = np.linspace(-1.0, 1.0, jaco2.CHAIN.n)
    for a, b in zip(f(q7), jaco2.CHAIN.fMe_eJe_python(q7), strict=True):  # type: ignore[misc]
        assert _bits(a) == _bits(b)
