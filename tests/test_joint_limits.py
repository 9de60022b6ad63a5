"""Joint-limit tables pinned to their sources value by value, and the Kortex start-up unwrap.

Sources, transcribed here (not read from the code under test):
* Adept Viper850, ViSP's vpRobotViper850 / vpSimulatorViper850 (SPEC section 3);
* Kinova Jaco-2 j2s7s300 (SPEC section 3): J1, J3, J5, J7 continuous; J2 47-313 deg,
  J4 30-330 deg, J6 65-295 deg; speeds 36 deg/s (J1-J4), 48 deg/s (J5-J7).
The limits are checked where they take effect: in the ``driver_info`` metadata of a recorded
log (what the supervisor and replay use), through the CLI.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import orjson
import pytest
from cli_helpers import spjctl
from mcap.reader import make_reader

from drivers.kortex.adapter import unwrap_start

INF = math.inf
VIPER850_DEG = {
    "hardware": ([-170.0, -190.0, -29.0, -190.0, -120.0, -360.0], [170.0, 45.0, 256.0, 190.0, 120.0, 360.0]),
    "simulator": ([-50.0, -135.0, -40.0, -190.0, -110.0, -184.0], [50.0, -40.0, 215.0, 190.0, 110.0, 184.0]),
}
JACO2_DEG = ([-INF, 47.0, -INF, 30.0, -INF, 65.0, -INF], [INF, 313.0, INF, 330.0, INF, 295.0, INF])
JACO2_SPEED_DEG = [36.0, 36.0, 36.0, 36.0, 48.0, 48.0, 48.0]


def driver_info(tmp_path: Path, *sets: str) -> dict[str, str]:
    log = tmp_path / "one.mcap"
    r = spjctl("run", "--log", str(log), "--set", "loop.max_iterations=1", *(x for s in sets for x in ("--set", s)))
    assert r.returncode in (0, 1), r.stderr  # one iteration: the budget ends it
    with open(log, "rb") as f:
        return next(dict(m.metadata) for m in make_reader(f).iter_metadata() if m.name == "driver_info")


def degrees(text: str) -> list[float]:
    return [math.degrees(v) if v is not None else None for v in orjson.loads(text)]


@pytest.mark.parametrize("which", ["hardware", "simulator"])
def test_viper850_limits_as_in_visp(tmp_path: Path, which: str) -> None:
    info = driver_info(tmp_path, f"robot.joint_limits={which}")
    lo, hi = VIPER850_DEG[which]
    assert info["name"] == "viper850-sim" and info["n_joints"] == "6"
    np.testing.assert_allclose(degrees(info["q_min"]), lo, rtol=0, atol=1e-12)
    np.testing.assert_allclose(degrees(info["q_max"]), hi, rtol=0, atol=1e-12)
    np.testing.assert_allclose(orjson.loads(info["qdot_max"]), [0.7] * 6)  # ViSP's default saturation


def test_viper850_urdf_carries_the_hardware_limits() -> None:
    import xml.etree.ElementTree as ET

    from drivers.models import viper850
    from drivers.urdf_gen import urdf_text

    root = ET.fromstring(urdf_text(viper850.MODEL))
    limits = [j.find("limit") for j in root.iter("joint") if j.get("type") == "revolute"]
    lo, hi = VIPER850_DEG["hardware"]
    assert len(limits) == 6
    np.testing.assert_allclose([math.degrees(float(x.get("lower"))) for x in limits], lo, atol=1e-9)
    np.testing.assert_allclose([math.degrees(float(x.get("upper"))) for x in limits], hi, atol=1e-9)


@pytest.mark.parametrize("sets", [["driver=jaco2-sim"], ["driver=kortex-fake", "robot.model=jaco2"]],
                         ids=["jaco2-sim", "kortex-fake"])
def test_jaco2_limits_as_kinova_gives_them(tmp_path: Path, sets: list[str]) -> None:
    info = driver_info(tmp_path, *sets)
    lo, hi = JACO2_DEG
    # JSON has no infinity: a continuous joint's limit is written as null
    got_lo = [-INF if v is None else v for v in degrees(info["q_min"])]
    got_hi = [INF if v is None else v for v in degrees(info["q_max"])]
    np.testing.assert_allclose(got_lo, lo, atol=1e-12)
    np.testing.assert_allclose(got_hi, hi, atol=1e-12)
    np.testing.assert_allclose(np.degrees(orjson.loads(info["qdot_max"])), JACO2_SPEED_DEG, atol=1e-12)
    assert info["roll_joint"] == "6"  # joint 7 rolls the camera (0-based 6)


def test_unwrap_start_prefers_the_branch_inside_the_limits_over_the_nearest() -> None:
    lo, hi = np.radians(JACO2_DEG[0]), np.radians(JACO2_DEG[1])
    # J2 reads 50 deg, the model's start says 400 deg (40 deg + one turn): 410 is nearest but
    # beyond 313 deg; 50 is inside. J6 reads 290, start -60: -70 is nearest but below 65 deg.
    raw = np.radians([10.0, 50.0, 0.0, 180.0, 0.0, 290.0, 0.0])
    q_ref = np.radians([0.0, 400.0, 0.0, 180.0, 0.0, -60.0, 0.0])
    q = unwrap_start(raw, q_ref, lo, hi)
    np.testing.assert_allclose(np.degrees(q), [10.0, 50.0, 0.0, 180.0, 0.0, 290.0, 0.0], atol=1e-9)
    # a continuous joint takes the nearest branch, in either direction
    q = unwrap_start(np.radians([350.0, 50.0, 10.0, 180.0, 200.0, 100.0, 5.0]),
                     np.radians([0.0, 50.0, 700.0, 180.0, -170.0, 100.0, -355.0]), lo, hi)
    np.testing.assert_allclose(np.degrees(q), [-10.0, 50.0, 730.0, 180.0, -160.0, 100.0, -355.0], atol=1e-9)


def test_unwrap_start_of_a_reading_no_branch_of_which_is_inside() -> None:
    # 320 deg on J2 (47..313) cannot be inside whatever the turn: the nearest branch is kept
    lo, hi = np.radians([47.0]), np.radians([313.0])
    np.testing.assert_allclose(np.degrees(unwrap_start(np.radians([320.0]), np.radians([-30.0]), lo, hi)), [-40.0])
    np.testing.assert_allclose(np.degrees(unwrap_start(np.radians([320.0]), np.radians([300.0]), lo, hi)), [320.0])


def test_unwrap_start_on_limits_exactly() -> None:
    lo, hi = np.radians([47.0]), np.radians([313.0])
    for deg in (47.0, 313.0):
        q = unwrap_start(np.radians([deg]), np.radians([deg - 360.0]), lo, hi)
        assert q[0] == pytest.approx(math.radians(deg), abs=1e-12)  # a limit itself is inside
