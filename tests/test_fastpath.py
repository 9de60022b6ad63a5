"""The fast control step (spjctl.fastpath) equals the reference composition of spjctl.laws.

Oracle: ``Controller.reference_step`` (the plain laws) on the same inputs, over
many random states of both arms and every law, plus hand-derived cases (the
closed-form pseudo-inverse of a one-column J_sp, ESM's 2 lambda tan(theta/2)).
"""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest

from drivers.models.viper850 import CHAIN as VIPER_CHAIN
from drivers.models.viper850 import EMC as VIPER_EMC
from drivers.models.viper850 import Q0 as VIPER_Q0
from spjctl import fastpath, laws
from spjctl.config import ControllerConfig, load_config
from spjctl.controller import SIGMA_FULL, SIGMA_RFM, Controller
from spjctl.geometry import homogeneous, inv_h, rot_x, rot_y, rot_z, translation
from spjctl.target import project, square_points

TOL = 1e-12
H = 0.045
P_O = square_points(H)
CDMO = translation(0.0, 0.0, 1.0)
S_STAR, Z_STAR = project(CDMO, P_O)

try:
    from drivers.models import jaco2

    ARMS = {"viper850": (VIPER_CHAIN, VIPER_EMC, VIPER_Q0, 5), "jaco2": (jaco2.CHAIN, jaco2.EMC, None, 6)}
except ImportError:  # pragma: no cover - the Jaco-2 model lands separately
    ARMS = {"viper850": (VIPER_CHAIN, VIPER_EMC, VIPER_Q0, 5)}

LAWS = {
    "esm": {"law": "esm", "gain": {"kind": "constant", "lam": 0.5}},
    "mjp": {"law": "mjp", "gain": {"kind": "constant", "lam": 0.5}},
    "mesm": {"law": "mesm", "gain": {"kind": "constant", "lam": 0.5}},
    "jpc_current": {"law": "jpc_current", "gain": {"kind": "constant", "lam": 0.5}},
    "jpc_desired": {"law": "jpc_desired", "gain": {"kind": "constant", "lam": 0.5}},
    "spjesm": {"law": "spjesm", "alpha": 0.75, "gain": {"kind": "constant", "lam": 0.5}},
    "spjasm": {"law": "spjasm"},
    "spjasm_visp": {"law": "spjasm", "gain": {"input": "visp"}},
    "spjasm_feature": {"law": "spjasm", "gain": {"input": "feature_error"}},
    "spjasm_hyst": {"law": "spjasm", "switching": "hysteresis", "tie_break": {"kappa": 0.2}},
    "esm_adaptive": {"law": "esm"},
    # a general part Jacobian (20): several columns, so the SVD path of roll-first mode
    "spjasm_general": {
        "law": "spjasm",
        "part_jacobian": [{"joint": 4, "axis": "wx", "value": 2.0}, {"joint": 6, "axis": "wz", "value": 1.0}],
    },
}


def controllers(law: dict, arm: str) -> tuple[Controller, Controller]:
    chain, eMc, _, roll = ARMS[arm]
    out = []
    for fast in (True, False):
        cfg = ControllerConfig.model_validate({**law, "fast_path": fast})
        out.append(Controller(cfg, S_STAR, Z_STAR, CDMO, eMc, chain.n, roll))
    assert out[0]._fast is not None and out[1]._fast is None
    return out[0], out[1]


def random_state(rng: np.random.Generator, arm: str) -> tuple:
    """A camera pose around the target (roll 0-180 deg, tilt, offset), its features and an eJe."""
    chain = ARMS[arm][0]
    roll = math.radians(rng.choice([rng.uniform(-180, 180), 180.0, 90.0, 179.0, 45.0]))
    tilt = math.radians(rng.uniform(-30, 30))
    t = rng.uniform(-0.15, 0.15, 3)
    cMo = homogeneous(rot_z(roll)) @ translation(*t) @ CDMO @ homogeneous(rot_y(tilt) @ rot_x(rng.uniform(-0.2, 0.2)))
    s, Z = project(cMo, P_O)
    q = rng.uniform(-math.pi, math.pi, chain.n)
    return s, Z, cMo, chain.eJe(q)


def assert_same(a, b, where: str, same_inputs: bool = True) -> None:
    """Fast output a equals reference output b within TOL (relative for cond).

    On the same inputs |e| is bit-identical; in a closed loop each path feeds
    itself, so the states drift apart by round-off and |e| agrees within TOL.
    """
    assert a.sigma == b.sigma, where
    assert a.rank == b.rank, where
    assert a.tie_break == b.tie_break, where
    scale = max(1.0, float(np.max(np.abs(b.qdot))))
    assert np.max(np.abs(a.qdot - b.qdot)) <= TOL * scale, (where, a.qdot, b.qdot)
    assert abs(a.lam - b.lam) <= TOL * max(1.0, abs(b.lam)), where
    if same_inputs:
        assert a.err_norm == b.err_norm and a.err_inf == b.err_inf, where
    else:
        assert a.err_norm == pytest.approx(b.err_norm, rel=TOL, abs=TOL), where
    assert (math.isnan(a.delta) and math.isnan(b.delta)) or abs(a.delta - b.delta) <= TOL, where
    assert a.cond == pytest.approx(b.cond, rel=TOL) or (math.isinf(a.cond) and math.isinf(b.cond)), where


@pytest.mark.parametrize("arm", sorted(ARMS))
@pytest.mark.parametrize("law", sorted(LAWS))
def test_fast_step_equals_reference_on_random_states(law: str, arm: str) -> None:
    # A seed fixed by the names (hash() of a str is salted per process: not reproducible).
    rng = np.random.default_rng(zlib.crc32(f"{law}/{arm}".encode()))
    fast, ref = controllers(LAWS[law], arm)
    modes = set()
    for i in range(150):
        if i % 25 == 0:  # new episodes now and then: the switching state starts over
            fast.reset()
            ref.reset()
        s, Z, cMo, eJe = random_state(rng, arm)
        a = fast.step(s, Z, cMo, eJe)
        b = ref.step(s, Z, cMo, eJe)
        assert_same(a, b, f"{law}/{arm} state {i}")
        modes.add(a.sigma)
    if LAWS[law]["law"].startswith("spj"):
        assert modes == {SIGMA_RFM, SIGMA_FULL}  # both modes were exercised


@pytest.mark.parametrize("arm", sorted(ARMS))
def test_along_a_closed_loop_trajectory(arm: str) -> None:
    """A kinematic servo loop (no simulator) at 180, 179 and 90 deg, fed to both paths.

    Both controllers see the reference loop's states, so the switching state
    evolves along a real trajectory (RFM, tie break, switch, full law). Run on
    their own, the two loops drift apart by round-off amplified by cond(J)
    (up to ~1e6 for the Jaco-2 here), so only the outcome is compared then.
    """
    chain, eMc, q0, _ = ARMS[arm]
    q0 = np.array(q0) if q0 is not None else np.array(jaco2.Q0)
    limit = np.full(chain.n, 0.7)
    for deg in (180.0, 179.0, 90.0):
        fast, ref = controllers(LAWS["spjasm"], arm)
        solo = controllers(LAWS["spjasm"], arm)[0]
        fMo = chain.fMe(q0) @ eMc @ homogeneous(rot_z(math.radians(deg))) @ CDMO
        q = qs = q0
        ties = 0
        for k in range(200):
            cMo = inv_h(chain.fMe(q) @ eMc) @ fMo
            s, Z = project(cMo, P_O)
            eJe = chain.eJe(q)
            a, b = fast.step(s, Z, cMo, eJe), ref.step(s, Z, cMo, eJe)
            assert_same(a, b, f"{arm} {deg} deg step {k}")
            ties += a.tie_break
            q = q + laws.saturate(b.qdot, limit) * 0.04
            cMo = inv_h(chain.fMe(qs) @ eMc) @ fMo
            s, Z = project(cMo, P_O)
            qs = qs + laws.saturate(solo.step(s, Z, cMo, chain.eJe(qs)).qdot, limit) * 0.04
        assert ties > 0 or deg != 180.0
        assert b.sigma == SIGMA_FULL and b.err_norm < 1e-3
        assert np.max(np.abs(qs - q)) < 1e-6


def test_exact_180_tie_break_fires_identically() -> None:
    """Pure 180 deg roll: a.e = 0 by symmetry; both paths take the tie break, same command."""
    fast, ref = controllers(LAWS["spjasm"], "viper850")
    eJe = VIPER_CHAIN.eJe(VIPER_Q0)
    cMo = homogeneous(rot_z(math.pi)) @ CDMO
    s, Z = project(cMo, P_O)
    a, b = fast.step(s, Z, cMo, eJe), ref.step(s, Z, cMo, eJe)
    assert a.tie_break and b.tie_break and a.sigma == SIGMA_RFM
    assert_same(a, b, "180 deg")
    # Hand-derived floor: |u| = kappa |e| / |a| on the roll joint, q_dot = -2 lambda u.
    J = laws.switched_part_jacobian(laws.interaction_matrix(s, Z), fast.L_star, fast.cVe, fast.J_p)
    e = (s - S_STAR).reshape(-1)
    u = 0.05 * np.linalg.norm(e) / np.linalg.norm(J[:, 5])
    assert abs(a.qdot[5]) == pytest.approx(2.0 * a.lam * u, rel=1e-12)
    assert np.count_nonzero(a.qdot) == 1


def test_rank_deficient_90_deg_mean_jacobian() -> None:
    """At exactly 90 deg (L + L*) of the square is rank 4: the rank-deficient branch of the pinv."""
    fast, ref = controllers(LAWS["esm"], "viper850")
    eJe = VIPER_CHAIN.eJe(VIPER_Q0)
    cMo = homogeneous(rot_z(math.pi / 2)) @ CDMO
    s, Z = project(cMo, P_O)
    a, b = fast.step(s, Z, cMo, eJe), ref.step(s, Z, cMo, eJe)
    assert a.rank == b.rank == 4
    assert_same(a, b, "90 deg")


def test_roll_first_closed_form_is_the_hand_derived_pseudo_inverse() -> None:
    """One non-zero column a: J_sp^+ e = (a.e / |a|^2) on that joint, rank 1, cond 1 (SPEC section 2)."""
    fast, _ = controllers({"law": "spjesm", "gain": {"kind": "constant", "lam": 0.5}}, "viper850")
    cMo = homogeneous(rot_z(math.radians(120.0))) @ translation(0.01, -0.02, 0.05) @ CDMO
    s, Z = project(cMo, P_O)
    out = fast.step(s, Z, cMo, VIPER_CHAIN.eJe(VIPER_Q0))
    assert out.sigma == SIGMA_RFM and out.rank == 1 and out.cond == 1.0
    # a by hand: column 6 of (L + L*) cVe J_p = (L + L*) . (alpha cVe[:, 5]), alpha = 1
    w = fast.cVe[:, 5]
    x, y, iz = s[:, 0], s[:, 1], 1.0 / Z
    Lw = np.empty(8)
    Lw[0::2] = -iz * w[0] + x * iz * w[2] + x * y * w[3] - (1 + x * x) * w[4] + y * w[5]
    Lw[1::2] = -iz * w[1] + y * iz * w[2] + (1 + y * y) * w[3] - x * y * w[4] - x * w[5]
    a = Lw + fast.L_star @ w
    e = (s - S_STAR).reshape(-1)
    expected = np.zeros(6)
    expected[5] = -2 * 0.5 * (a @ e) / (a @ a)
    np.testing.assert_allclose(out.qdot, expected, rtol=1e-13, atol=0)


def test_esm_first_command_is_pure_roll_2_lambda_tan_half() -> None:
    """Hand-derived (SPEC section 2): eMc = I, eJe = I, pure roll theta -> w_z = 2 lambda tan(theta/2)."""
    cfg = ControllerConfig.model_validate(LAWS["esm"])
    ctrl = Controller(cfg, S_STAR, Z_STAR, CDMO, np.eye(4), 6, 5)
    assert ctrl._fast is not None
    for deg, expected in ((140.0, 2.747), (165.0, 7.596), (175.0, 22.90)):
        cMo = homogeneous(rot_z(math.radians(deg))) @ CDMO
        s, Z = project(cMo, P_O)
        q = ctrl.step(s, Z, cMo, np.eye(6)).qdot
        assert abs(q[5]) == pytest.approx(2 * 0.5 * math.tan(math.radians(deg) / 2), rel=1e-9)
        assert abs(q[5]) == pytest.approx(expected, abs=5e-3)
        assert np.max(np.abs(q[:5])) < 1e-9 * abs(q[5])


def test_svd_is_bit_identical_to_numpy_and_pinv_to_laws() -> None:
    rng = np.random.default_rng(7)
    for shape in ((8, 6), (8, 7), (6, 8)):
        for _ in range(200):
            J = rng.normal(size=shape)
            if rng.random() < 0.3:  # rank-deficient
                J[:, : shape[1] // 2] = J[:, shape[1] // 2 : 2 * (shape[1] // 2)] * rng.normal()
            U, sv, Vt = np.linalg.svd(J, full_matrices=False)
            U2, sv2, Vt2 = fastpath.svd_reduced(J)
            assert np.array_equal(U, U2) and np.array_equal(sv, sv2) and np.array_equal(Vt, Vt2)
            p = laws.pinv(J)
            P, r, c = fastpath.pinv_matrix(J)
            assert np.array_equal(p.J_pinv, P) and p.rank == r and p.cond == c
            e = rng.normal(size=shape[0])
            u, r2, c2 = laws.pinv_solve(J, e)
            assert np.array_equal(u, fastpath.pinv_solve(J, e)[0]) and r2 == r and c2 == c
            # The vector form is the matrix form applied to e, to the last bits.
            assert np.allclose(u, p.J_pinv @ e, rtol=1e-12, atol=1e-12)
    z = fastpath.pinv_matrix(np.zeros((8, 6)))
    assert z[1] == 0 and math.isinf(z[2]) and not z[0].any()


def test_non_finite_jacobian_raises_instead_of_hanging() -> None:
    """LAPACK's dgesdd never returns on an Inf entry (np.linalg.svd hangs); the fast path raises."""
    J = np.ones((8, 6))
    for bad in (math.inf, math.nan):
        J[2, 3] = bad
        with pytest.raises(np.linalg.LinAlgError):
            fastpath.pinv_matrix(J)
    J[2, 3] = math.nan
    with pytest.raises(np.linalg.LinAlgError):
        laws.pinv(J)  # the reference raises on NaN too


def test_config_switch_selects_the_reference() -> None:
    assert load_config(None).controller.fast_path is True
    cfg = load_config(None, ["controller.fast_path=false"])
    ctrl = Controller(cfg.controller, S_STAR, Z_STAR, CDMO, VIPER_EMC, 6, 5)
    assert ctrl._fast is None
    # Every law of the config has a fast step, except the Table 10 laws, which the fast path
    # hands to the reference by design (spjctl.classic_task; tests/test_laws_classic.py).
    from spjctl.classic_task import CLASSIC_LAWS

    config_laws = set(ControllerConfig.model_fields["law"].annotation.__args__)
    assert fastpath.FAST_LAWS | CLASSIC_LAWS == config_laws
    assert not fastpath.FAST_LAWS & CLASSIC_LAWS


def test_recorded_fast_run_replays_bit_exact(tmp_path) -> None:
    """A run recorded through the fast path replays with a maximum difference of exactly 0."""
    from spjctl.episode import run_episode
    from spjctl.replay import replay

    cfg = load_config(None, ["scenario.roll_deg=170", "loop.max_iterations=60"])
    result, path = run_episode(cfg, tmp_path / "fast.mcap")
    assert path is not None and result.metrics.iterations == 60
    rep = replay(path)
    assert rep.steps == 60 and rep.max_diff == 0.0 and rep.ok


def test_bench_pinv_section_and_bad_section(tmp_path) -> None:
    """`spjctl bench` runs a section and writes its JSON (no timing asserted); a bad section is exit 2."""
    import json

    from typer.testing import CliRunner

    from spjctl.cli import app

    out = tmp_path / "b.json"
    r = CliRunner().invoke(app, ["bench", "--only", "pinv", "--repeat", "3", "--json", str(out)])
    assert r.exit_code == 0, r.output
    data = json.loads(out.read_text())
    assert data["machine"]["cores"] >= 1 and "numpy" in data["machine"]["versions"]
    head, *rows = data["pinv"]
    assert head["states"] == [140.0, 175.0, 179.0, 179.9]
    by = {row["method"].split(" ")[0]: row for row in rows}
    assert by["fastpath.pinv_solve"]["max_rel_diff_vs_reference"] == 0.0
    assert by["laws.pinv_solve"]["max_rel_error_vs_exact"] < 1e-11
    r = CliRunner().invoke(app, ["bench", "--only", "steps,nope"])
    assert r.exit_code == 2 and "nope" in r.output
