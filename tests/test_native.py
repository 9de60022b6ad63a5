"""The compiled twin of the simulator's truth (spjctl._native) gives the Python path's numbers bit
for bit, is used only when it does, and never changes what bad input does.

The Python path is itself checked against hand-derived cases (tests/test_sim_truth.py: a 1e-10 rad
move of each joint moves the camera by the model's amount, PyBullet agrees to float32; the 180 deg
run's iteration counts); those tests now run through the compiled view, so here the two paths are
compared with each other, whole episodes included.
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from drivers.models import get_model
from spjctl import native
from spjctl.config import load_config
from spjctl.driver import make_driver
from spjctl.geometry import inv_h
from spjctl.loop import run_loop
from spjctl.sink import NullSink
from spjctl.target import project

needs_twin = pytest.mark.skipif(not native.available(), reason=f"compiled twin not in use: {native.status()}")

ROOT = Path(__file__).resolve().parents[1]


def _bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a).tobytes()


def _python_view(chain, q, eMc, fMo, pts, scale, offset):  # type: ignore[no-untyped-def]
    fMe, eJe = chain.fMe_eJe_python(q)
    fMc = fMe @ eMc
    cMo = inv_h(fMc) @ fMo
    with np.errstate(divide="ignore", invalid="ignore"):
        s, Z = project(cMo, pts)
        return eJe, fMc, cMo, s, Z, s * scale + offset


@needs_twin
@pytest.mark.parametrize("name", ["viper850", "jaco2"])
def test_view_is_the_python_path_bit_for_bit(name: str) -> None:
    """Random joints over the whole range, near 0 and pi, signed zeros, huge angles."""
    model = get_model(name)
    chain, n = model.chain, model.chain.n
    rng = np.random.default_rng(7)
    pts = np.array([[-0.05, -0.05, 0.0], [0.05, -0.05, 0.0], [0.05, 0.05, 0.0], [-0.05, 0.05, 0.0]])
    fMo = chain.fMe(model.q0) @ model.eMc @ np.array(
        [[-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.5], [0.0, 0.0, 0.0, 1.0]])
    scale, offset = np.array([868.0, 868.0]), np.array([320.0, 240.0])
    params = native.dh_params(chain)
    qs = [rng.uniform(-math.pi, math.pi, n) for _ in range(300)]
    qs += [np.full(n, v) for v in (0.0, -0.0, math.pi, -math.pi, 1e-300, 1e6)]
    qs += [model.q0 + rng.normal(size=n) * 1e-9 for _ in range(20)]
    for q in qs:
        got = native.view(params, q, np.ascontiguousarray(chain.tool), model.eMc, fMo, pts, scale, offset)
        want = _python_view(chain, q, model.eMc, fMo, pts, scale, offset)
        for g, w in zip(got, want, strict=True):
            assert g.shape == w.shape and g.dtype == np.float64 and g.flags.c_contiguous and g.flags.writeable
            assert _bits(g) == _bits(w), q
        fMe, eJe = native.fk_jacobian(params, q, np.ascontiguousarray(chain.tool))
        pM, pJ = chain.fMe_eJe_python(q)
        assert all(_bits(a) == _bits(b) for a, b in zip(chain.fMe_eJe(q), (pM, pJ), strict=True))
        assert _bits(fMe) == _bits(pM) and _bits(eJe) == _bits(pJ)


@needs_twin
def test_nan_and_inf_joints_behave_as_on_the_python_path() -> None:
    model = get_model("viper850")
    params, tool = native.dh_params(model.chain), np.ascontiguousarray(model.chain.tool)
    q = model.q0.copy()
    q[2] = math.nan
    fMe, eJe = native.fk_jacobian(params, q, tool)
    pM, pJ = model.chain.fMe_eJe_python(q)
    assert np.array_equal(fMe, pM, equal_nan=True) and np.array_equal(eJe, pJ, equal_nan=True)
    assert np.isnan(fMe[:3]).any()
    q[2] = math.inf
    with pytest.raises(ValueError, match="math domain error"):  # math.cos(inf) raises; so does the twin
        native.fk_jacobian(params, q, tool)
    for walk in (model.chain.fMe_eJe, model.chain.fMe_eJe_python):
        with pytest.raises(ValueError, match="math domain error"):
            walk(q)


@needs_twin
def test_the_twin_refuses_what_it_cannot_take_with_type_error() -> None:
    """Wrong length, dtype, layout or rank: TypeError (the callers then take the Python path)."""
    model = get_model("viper850")
    params, tool = native.dh_params(model.chain), np.ascontiguousarray(model.chain.tool)
    q = model.q0
    for bad in (q[:-1], np.append(q, 0.0), q.astype(np.float32), q.astype(int), np.repeat(q, 2)[::2],
                q.reshape(-1, 1), list(q)):
        with pytest.raises(TypeError):
            native.fk_jacobian(params, bad, tool)
    with pytest.raises(TypeError):
        native.fk_jacobian(params[:-1], q, tool)
    with pytest.raises(TypeError):
        native.fk_jacobian(params, q, tool[:3])
    with pytest.raises(TypeError):
        native.fk_jacobian(params, q)  # type: ignore[call-arg]


class _Hash(NullSink):
    """Every iteration's q, s, Z, cMo, cMo_true, eJe and command, hashed."""

    def __init__(self) -> None:
        self.h = hashlib.sha256()
        self.n = 0

    def iteration(self, rec) -> None:  # type: ignore[no-untyped-def]
        self.n += 1
        for a in (rec.obs.q, rec.obs.s, rec.obs.Z, rec.obs.cMo, rec.obs.cMo_true, rec.obs.fMc_true, rec.eJe,
                  rec.applied):
            self.h.update(b"-" if a is None else _bits(np.asarray(a, dtype=np.float64)))


def _episode(sets: list[str], compiled: bool) -> tuple[str, int, str]:
    cfg = load_config(None, ["record.enabled=false", *sets])
    drv = make_driver(cfg)
    try:
        assert (drv._view is not None) == (cfg.camera.kind == "analytic" and get_model(
            cfg.robot.model or cfg.driver.removesuffix("-sim")).chain.__class__.__name__ == "DHChain")
        if not compiled:
            drv._view = None  # the Python path
        sink = _Hash()
        res = run_loop(cfg, drv, sink)
    finally:
        drv.close()
    return sink.h.hexdigest(), sink.n, res.reason


@needs_twin
@pytest.mark.parametrize(
    "sets",
    [
        ["driver=viper850-sim"],  # the 180 deg run
        ["driver=viper850-sim", "scenario.roll_deg=140", "controller.law=mesm", "loop.max_iterations=120"],
        ["driver=viper850-sim", "camera.noise_px=0.5", "seed=3", "loop.max_iterations=80"],
        ["driver=viper850-sim", "camera.pose_source=truth", "loop.max_iterations=60"],
        ["driver=viper850-sim", "camera.fov=enforce", "scenario.tilt_deg=25", "loop.max_iterations=60"],
        ["driver=viper850-sim", "inject.fx=1.1", "inject.depth_scale=0.8", "loop.max_iterations=60"],
        ["driver=jaco2-sim", "scenario.roll_deg=120", "loop.max_iterations=80"],
    ],
    ids=["180deg", "mesm140", "noise", "pose-truth", "fov-tilt", "inject", "jaco2"],
)
def test_an_episode_is_the_same_on_either_path(sets: list[str]) -> None:
    compiled, python = _episode(sets, True), _episode(sets, False)
    assert compiled == python
    assert compiled[1] > 10


@needs_twin
def test_read_of_an_odd_q_takes_the_python_path() -> None:
    """A q someone set to a strided view or float32 array still reads, on the Python path."""
    cfg = load_config(None, ["driver=viper850-sim", "record.enabled=false"])
    drv, ref = make_driver(cfg), make_driver(cfg)
    try:
        ref._view = None
        q = drv.q
        for odd in (np.repeat(q, 2)[::2], q.astype(np.float32)):
            drv.q = ref.q = odd
            got, want = drv.read(), ref.read()
            for a, b in ((got.s, want.s), (got.cMo_true, want.cMo_true), (drv.eJe(got.q), ref.eJe(want.q))):
                assert _bits(a) == _bits(b)
    finally:
        drv.close()
        ref.close()


@needs_twin
def test_a_twin_that_differs_is_not_used(monkeypatch: pytest.MonkeyPatch) -> None:
    """One product one bit off (another BLAS kernel, other compiler flags): the check finds it."""
    real = native._c

    class OffByOneBit:
        def __getattr__(self, name: str):  # type: ignore[no-untyped-def]
            return getattr(real, name)

        @staticmethod
        def mat44(A: np.ndarray, B: np.ndarray) -> np.ndarray:
            C = real.mat44(A, B)
            C[1, 2] = np.nextafter(C[1, 2], math.inf)
            return C

    monkeypatch.setattr(native, "_c", OffByOneBit())
    assert "4x4 product" in native._check()

    class WalkOff(OffByOneBit):
        mat44 = staticmethod(real.mat44)

        @staticmethod
        def fk_jacobian(params: np.ndarray, q: np.ndarray, tool: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            M, J = real.fk_jacobian(params, q, tool)
            J[0, 0] = np.nextafter(J[0, 0], math.inf)
            return M, J

    monkeypatch.setattr(native, "_c", WalkOff())
    assert "DH walk" in native._check()


@pytest.mark.parametrize("value", ["0", "off", "FALSE", " no "])
def test_switched_off_by_the_environment_and_said_so(value: str) -> None:
    code = "from spjctl import native; print(native.available(), native.status())"
    env = {**os.environ, "SPJCTL_NATIVE": value}
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == f"False Python (off (SPJCTL_NATIVE={value.strip()}))"


@needs_twin
@pytest.mark.parametrize("value", ["1", "", "on"])
def test_on_unless_switched_off(value: str) -> None:
    code = "from spjctl import native; print(native.available())"
    env = {**os.environ, "SPJCTL_NATIVE": value}
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "True"


def test_a_run_on_the_python_path_is_the_same_run(tmp_path: Path) -> None:
    """spjctl run with SPJCTL_NATIVE=0 and without: the same outcome, iterations and metrics line."""
    import json

    outs = []
    for value in ("0", "1"):
        env = {**os.environ, "SPJCTL_NATIVE": value, "MPLBACKEND": "Agg"}
        got = subprocess.run([sys.executable, "-m", "spjctl", "run", "--no-record", "--json"],
                             env=env, cwd=tmp_path, capture_output=True, text=True)
        assert got.returncode == 0, got.stderr
        outs.append(json.loads(got.stdout))
    a, b = outs
    assert a["reason"] == b["reason"] == "converged"
    assert a["metrics"] == b["metrics"] and a["metrics"]["iterations"] == 177


def test_the_twin_is_built_and_in_use_where_a_compiler_is() -> None:
    """pip install -e . builds spjctl._native wherever there is a C compiler (CI has one): a
    build that silently failed would leave every test above skipped and the loop slow."""
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler here: the Python path runs (the same numbers)")
    if os.environ.get("SPJCTL_NATIVE") == "0":
        pytest.skip("switched off by SPJCTL_NATIVE=0")
    assert native.available(), native.status()


@needs_twin
def test_pose_check_is_the_python_check() -> None:
    """PoseSolver with the compiled look at solvePnP's answer and without it: the same pose (bits)
    or the same refusal, on exact, noisy, wrong (far off), degenerate, behind-camera and NaN points,
    and at the reprojection bound itself."""
    from drivers.cameras import PoseSolver
    from spjctl.target import square_points

    pts = square_points(0.05)
    K = np.array([[868.0, 0.0, 320.0], [0.0, 868.0, 240.0], [0.0, 0.0, 1.0]])
    rng = np.random.default_rng(11)
    for method in ("ippe_square", "ippe", "sqpnp"):
        for bound in (2.0, 0.5, 1e-9):
            fast, slow = PoseSolver(pts, K, None, method, bound), PoseSolver(pts, K, None, method, bound)
            assert fast.checked is not None
            slow.checked = None
            cases = []
            for _ in range(60):
                cMo = np.eye(4)
                a = rng.uniform(-math.pi, math.pi)
                cMo[:3, :3] = [[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]]
                cMo[:3, 3] = [rng.normal() * 0.05, rng.normal() * 0.05, rng.uniform(0.2, 1.0)]
                s, _ = project(cMo, pts)
                uv = s * 868.0 + [320.0, 240.0]
                cases += [uv, uv + rng.normal(size=uv.shape) * rng.choice([0.3, 3.0, 60.0])]
            cases += [np.full((4, 2), 100.0), np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]]),
                      np.array([[1e308, 1e308]] * 4), np.full((4, 2), math.nan)]
            for uv in cases:
                uv = np.ascontiguousarray(uv, dtype=np.float64)
                a, b = fast(uv), slow(uv)
                assert (a is None) == (b is None), (method, bound, uv.tolist())
                if a is not None:
                    assert _bits(a) == _bits(b) and a.flags.writeable and a.flags.c_contiguous
            # Non-contiguous image points: the Python lines, the same answer as without the twin.
            strided = np.repeat(np.ascontiguousarray(cases[0]), 2, axis=0)[::2]
            a, b = fast(strided), slow(strided)
            assert (a is None) == (b is None) and (a is None or _bits(a) == _bits(b))


@needs_twin
def test_pose_check_refuses_non_finite_and_behind_camera_answers() -> None:
    """Hand-made solvePnP answers: NaN or Inf in rvec or tvec, a point behind the camera, a sum
    that overflows, and an exact one at the bound."""
    from spjctl.target import square_points

    pts = square_points(0.05)
    K = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])
    R = np.eye(3)
    t = np.array([[0.0], [0.0], [0.5]])
    uv = np.ascontiguousarray(pts[:, :2] / 0.5 * 800.0 + [320.0, 240.0])
    zero = np.zeros((3, 1))
    good = native.pose_checked(uv, zero, t, R, pts, K, 0.0)  # exact: error 0 <= 0
    assert good is not None and _bits(good[:3, 3]) == _bits(t.ravel()) and np.array_equal(good[:3, :3], R)
    for rv, tv in (([math.nan, 0, 0], t), ([0, math.inf, 0], t), (zero, [0, math.nan, 0.5]),
                   (zero, [0, 0, -0.5]), ([1e308, 1e308, 0], t)):
        got = native.pose_checked(uv, np.array(rv, dtype=np.float64).reshape(3, 1),
                                  np.array(tv, dtype=np.float64).reshape(3, 1), R, pts, K, 2.0)
        assert got is None, (rv, tv)
    shifted = uv.copy()
    shifted[2, 0] += 3.0  # one point 3 px off: refused at 2 px, taken at 3 px
    assert native.pose_checked(shifted, zero, t, R, pts, K, 2.0) is None
    assert native.pose_checked(shifted, zero, t, R, pts, K, 3.0) is not None


@needs_twin
def test_dh_chains_take_the_compiled_walk_once_it_is_checked() -> None:
    """native.available() hands the walk to spjctl.kinematics: DHChain.fMe_eJe then runs it (the
    tie break's IK, the simulator's fMc) with the Python walk's numbers."""
    from spjctl import kinematics

    assert native.available() and kinematics._COMPILED[0] is native._c.fk_jacobian
    model = get_model("jaco2")
    calls = []
    real = kinematics._COMPILED[0]

    def spy(*a):  # type: ignore[no-untyped-def]
        calls.append(1)
        return real(*a)

    kinematics.use_compiled_walk(spy)
    try:
        q = model.q0 + 0.1
        got, want = model.chain.fMe_eJe(q), model.chain.fMe_eJe_python(q)
        assert calls and all(_bits(a) == _bits(b) for a, b in zip(got, want, strict=True))
        calls.clear()
        model.chain.fMe_eJe(q.tolist())  # not an array: the Python walk
        assert not calls
    finally:
        kinematics.use_compiled_walk(real)
