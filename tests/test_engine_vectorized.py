"""The vectorized executor gives the single-episode loop's answers (issue 15, Build 3).

For every episode of a small grid -- every law with a vectorized form,
saturation on and off, joint-limit stops (the supervisor's and the loop's),
both switching modes, the tie break at exactly 180 deg, a diverging law --
the same outcome, iteration and RFM counts, and every metric within 1e-9
relative. Absolute floors only where a metric is round-off itself: the final
pose residual of a converged run (1e-9 mm / deg, 1e-12 m of a 1 m arm), |e|_2
at the goal (1e-15), depth excursions (1e-9 mm). The joint of a saturated
maximum is a tie (|q_dot_j| = limit on several steps/joints) and is compared
only when the maximum is not the limit. Episodes started at an exact
equilibrium of their law (ESM-type laws at exactly 180 deg) are named by the
executor (``note``) and checked for outcome only where round-off can decide it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from spjctl.config import config_to_dict, validate
from spjctl.experiments.executors import batched as bt
from spjctl.experiments.executors.process import run_item
from spjctl.experiments.executors.vectorized import run_items_vectorized, vector_reason
from spjctl.laws import interaction_matrix, pinv_solve

CONST = {"kind": "constant", "lam": 0.5}
LAWS: dict[str, dict[str, Any]] = {
    "esm": {"law": "esm", "gain": CONST},
    "spjesm": {"law": "spjesm", "gain": CONST, "alpha": 0.75},
    "spjasm": {"law": "spjasm"},
    "spjasm_visp_hyst": {"law": "spjasm", "gain": {"kind": "adaptive", "input": "visp"}, "switching": "hysteresis",
                         "hysteresis_deg": 2.0},
    "spjesm_notie": {"law": "spjesm", "gain": CONST, "tie_break": {"kappa": 0.0}},
    "mjp": {"law": "mjp", "gain": CONST},
    "jpc_current": {"law": "jpc_current", "gain": CONST},
    "jpc_desired": {"law": "jpc_desired", "gain": CONST},
    "esm_adaptive_fe": {"law": "esm", "gain": {"kind": "adaptive", "input": "feature_error"}},
}
THRESHOLDS = [1e-3]
ABS = {"final_translation_mm": 1e-9, "final_rotation_deg": 1e-9, "final_error_norm": 1e-15, "retreat_m": 1e-12,
       "advance_m": 1e-12, "max_qdot_cmd": 1e-15, "max_qdot_cmd_signed": 1e-15, "peak_energy_cmd": 1e-30}


def _items() -> list[dict[str, Any]]:
    items = []
    scenarios = [(60.0, 0.0, (0.0, 0.0, 0.0)), (140.0, 10.0, (0.0, 0.0, 0.0)), (180.0, 0.0, (0.0, 0.0, 0.0)),
                 (0.0, 0.0, (0.0, 0.0, -0.2))]  # the last: the goal needs q5 beyond its limit
    for name, ctrl in LAWS.items():
        for roll, tilt, tr in scenarios:
            for sat in (True, False):
                data = {"controller": ctrl, "scenario": {"roll_deg": roll, "tilt_deg": tilt, "translation": list(tr)},
                        "robot": {"saturate": sat}, "loop": {"max_iterations": 350}, "record": {"enabled": False}}
                items.append({"index": len(items), "id": f"{name}_{roll:g}_{tilt:g}_{tr[2]:g}_{sat}",
                              "config": config_to_dict(validate(data, name))})
    items.append({"index": len(items), "id": "mesm_truth_140", "config": config_to_dict(validate(
        {"controller": {"law": "mesm", "gain": CONST}, "camera": {"pose_source": "truth"},
         "scenario": {"roll_deg": 140.0, "tilt_deg": 5.0}, "loop": {"max_iterations": 350}}, "mesm"))})
    return items


@pytest.fixture(scope="module")
def both() -> tuple[list[dict[str, Any]], dict[int, dict[str, Any]], dict[int, dict[str, Any]]]:
    items = _items()
    vec = run_items_vectorized(items, THRESHOLDS)
    loop = {it["index"]: run_item(it, THRESHOLDS) for it in items}
    return items, vec, loop


def _close(key: str, a: Any, b: Any) -> bool:
    if a is None or b is None:
        return a is b
    if isinstance(a, int) and isinstance(b, int):
        return a == b
    a, b = float(a), float(b)
    if math.isinf(a) or math.isinf(b):
        return a == b
    return abs(a - b) <= 1e-9 * max(abs(a), abs(b)) + ABS.get(key, 0.0)


def test_every_episode_ran_vectorized(both) -> None:
    items, vec, _ = both
    assert -1 not in vec, vec.get(-1)
    assert sorted(vec) == [it["index"] for it in items]
    assert all(vec[i]["executor"] == "vectorized" for i in vec)


def test_same_outcomes_counts_and_metrics_as_the_loop(both) -> None:
    items, vec, loop = both
    reasons = set()
    bad = []
    for it in items:
        i, name = it["index"], it["id"]
        v, r = vec[i], loop[i]
        reasons.add(r["reason"])
        if v.get("note"):  # round-off decides: named by the executor (see module docstring)
            continue
        if (v["reason"], v["metrics"]["iterations"], v["metrics"]["rfm_iterations"]) != (
                r["reason"], r["metrics"]["iterations"], r["metrics"]["rfm_iterations"]):
            bad.append((name, "outcome", v["reason"], r["reason"], v["metrics"]["iterations"],
                        r["metrics"]["iterations"]))
            continue
        vmax = np.asarray(validate(it["config"], name).robot.speed_limit or 0.7)
        for src in ("metrics", "extras"):
            for key, want in r[src].items():
                got = v[src][key]
                if key.endswith("_joint"):
                    peak = r[src].get(key.replace("_joint", "")) or r["metrics"]["max_qdot_applied"]
                    if key == "max_qdot_applied_joint" and abs(peak - float(np.max(vmax))) < 1e-9:
                        continue  # the limit itself: a tie between steps and joints
                if not _close(key, got, want):
                    bad.append((name, key, got, want))
    assert bad == []
    # the grid reaches what it is meant to cover
    assert {"converged", "joint_limit", "budget"} <= reasons


def test_the_tie_break_and_both_switching_modes_are_exercised(both) -> None:
    items, vec, loop = both
    by = {it["id"]: it["index"] for it in items}
    tie = loop[by["spjasm_180_0_0_True"]]["metrics"]["tie_break_iterations"]
    assert tie > 0 and vec[by["spjasm_180_0_0_True"]]["metrics"]["tie_break_iterations"] == tie
    assert loop[by["spjesm_notie_180_0_0_True"]]["metrics"]["tie_break_iterations"] == 0
    assert loop[by["spjasm_visp_hyst_140_10_0_True"]]["metrics"]["rfm_iterations"] > 0


def test_exact_equilibria_are_named() -> None:
    items = [{"index": 0, "id": "esm180", "config": config_to_dict(validate(
        {"controller": {"law": "esm", "gain": CONST}, "loop": {"max_iterations": 5}}, "t"))}]
    res = run_items_vectorized(items, [])
    assert "equilibrium" in res[0]["note"]


def test_what_has_no_vectorized_form_is_said() -> None:
    noisy = "camera noise (seeded per episode in the loop)"
    assert vector_reason(validate({"camera": {"noise_px": 0.5}}, "t")) == noisy
    assert "MESM" in vector_reason(validate({"controller": {"law": "mesm", "gain": CONST}}, "t"))
    assert vector_reason(validate({"camera": {"kind": "rendered"}}, "t")) is not None
    items = [{"index": 0, "config": config_to_dict(validate({"camera": {"noise_px": 0.5}}, "t"))}]
    out = run_items_vectorized(items, [])
    assert 0 not in out and out[-1]["fallbacks"] == {0: "camera noise (seeded per episode in the loop)"}


def test_batched_pieces_match_their_single_episode_forms() -> None:
    """Hand-checkable pieces: L_s (3) and the pseudo-inverse rule against spjctl.laws."""
    rng = np.random.default_rng(3)
    s = rng.uniform(-0.2, 0.2, (5, 8))
    Z = rng.uniform(0.5, 1.5, (5, 4))
    L = bt.interaction(s, Z)
    for b in range(5):
        assert np.array_equal(L[b], interaction_matrix(s[b].reshape(4, 2), Z[b]))
    J = rng.normal(size=(5, 8, 6))
    J[1, :, 5] = J[1, :, 4]  # rank 5: the SVD path drops sigma_min
    e = rng.normal(size=(5, 8))
    u, rank, cond = bt.lstsq_solve(J, e, np.zeros(5))
    for b in range(5):
        ur, rr, cr = pinv_solve(J[b], e[b])
        assert rank[b] == rr and np.allclose(u[b], ur, rtol=1e-12, atol=1e-12) and math.isclose(cond[b], cr,
                                                                                                rel_tol=1e-12)
