"""Robot models as data (issue 12.1, 15.4): registry, layering, sources, model selection."""

from __future__ import annotations

import ast
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import one_line, spjctl

from drivers.models import MODEL_NAMES, SIM_DRIVER_MODELS, get_model, jaco2, viper850
from drivers.models.robot import RobotModel
from drivers.sim import SimDriver, make_sim
from spjctl.config import ROBOT_MODELS, ConfigError, RunConfig, load_config
from spjctl.driver import available_drivers
from spjctl.geometry import homogeneous, rxyz

ROOT = Path(__file__).resolve().parents[1]
DRIVERS = ROOT / "drivers"


def test_every_model_loads_and_is_consistent() -> None:
    for name in MODEL_NAMES:
        m = get_model(name)
        assert isinstance(m, RobotModel) and m.name == name
        lo, hi = m.limits("hardware")
        assert lo.shape == hi.shape == m.qdot_max.shape == m.q0.shape == (m.n,)
        assert np.all((m.q0 >= lo) & (m.q0 <= hi)), name
        assert m.eMc.shape == (4, 4)
        assert not m.q0.flags.writeable and not m.qdot_max.flags.writeable  # shared tables stay put
    with pytest.raises(KeyError, match="known models: viper850, jaco2, gen3, gen3-6dof"):
        get_model("ur5")


def test_config_names_and_entry_points_follow_the_registry() -> None:
    assert ROBOT_MODELS == MODEL_NAMES  # the core names models without importing drivers
    drivers = available_drivers()
    for name in [*SIM_DRIVER_MODELS, "sim"]:
        assert drivers[name] == "drivers.sim:make_sim"


def test_a_model_that_contradicts_itself_is_refused() -> None:
    m = viper850.MODEL
    with pytest.raises(ValueError, match="q0 has 5 values for 6 joints"):
        RobotModel(
            name="bad", chain=m.chain, eMc=m.eMc, joint_limits=m.joint_limits, qdot_max=m.qdot_max,
            q0=np.zeros(5), roll_joint=5, intrinsics_640=m.intrinsics_640,
        )
    with pytest.raises(ValueError, match="roll_joint 6 out of range"):
        RobotModel(
            name="bad", chain=m.chain, eMc=m.eMc, joint_limits=m.joint_limits, qdot_max=m.qdot_max,
            q0=m.q0, roll_joint=6, intrinsics_640=m.intrinsics_640,
        )
    with pytest.raises(KeyError, match="jaco2 has no 'simulator' joint limits"):
        jaco2.MODEL.limits("simulator")


# -- layering: models are data, the URDF writer and the cameras import no robot ------------

MATH = {"__future__", "math", "numpy", "dataclasses", "importlib", "spjctl.geometry", "spjctl.kinematics",
        "drivers.models.robot"}


def _imports(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
    return out


def test_model_modules_import_nothing_but_math() -> None:
    for f in sorted((DRIVERS / "models").glob("*.py")):
        assert _imports(f) <= MATH, (f.name, _imports(f) - MATH)


def test_no_urdf_writer_or_camera_imports_a_robot() -> None:
    robots = {f"drivers.models.{n}" for n in ("viper850", "jaco2", "gen3")} | {"drivers.viper850", "drivers.jaco2"}
    for f in ("urdf_gen.py", "cameras.py", "rendered_camera.py", "opencv_camera.py", "apriltag.py"):
        imported = _imports(DRIVERS / f)
        assert not imported & robots, (f, imported & robots)
        assert "drivers.models" not in imported or f == "urdf_gen.py", f  # the registry: urdf_gen.main only
    # And importing them loads no robot module (nor PyBullet for a model).
    code = (
        "import sys, drivers.urdf_gen, drivers.cameras, drivers.rendered_camera;"
        "print(sorted(m for m in sys.modules if m.startswith('drivers.models.') and m != 'drivers.models.robot'))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]"
    code = "import sys, drivers.models; drivers.models.get_model('gen3'); print('pybullet' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "False"


# -- the tables, pinned to their sources -------------------------------------------------


def test_viper850_tables_are_visps() -> None:
    # ViSP vpViper850 / vpSimulatorViper850 as quoted in SPEC section 3 (deg, m, px).
    lo, hi = viper850.MODEL.limits("hardware")
    assert np.degrees(lo).tolist() == pytest.approx([-170, -190, -29, -190, -120, -360], abs=1e-12)
    assert np.degrees(hi).tolist() == pytest.approx([170, 45, 256, 190, 120, 360], abs=1e-12)
    lo, hi = viper850.MODEL.limits("simulator")
    assert np.degrees(lo).tolist() == pytest.approx([-50, -135, -40, -190, -110, -184], abs=1e-12)
    assert np.degrees(hi).tolist() == pytest.approx([50, -40, 215, 190, 110, 184], abs=1e-12)
    assert viper850.MODEL.qdot_max.tolist() == [0.7] * 6
    assert viper850.MODEL.intrinsics_640 == (868.0, 869.0, 320.0, 240.0)
    eMc = homogeneous(
        rxyz(math.radians(0.1527764261), math.radians(1.285092455), math.radians(-90.75777848)),
        np.array([-0.04558630174, -0.00134326752, 0.001000828017]),
    )
    np.testing.assert_array_equal(viper850.MODEL.eMc, eMc)
    np.testing.assert_array_equal(viper850.MODEL.q0, [0.0, -math.pi / 2, math.pi, 0.0, math.pi / 2, 0.0])
    rows = [(r.a, r.d, r.alpha, r.offset) for r in viper850.CHAIN.rows]
    P = math.pi
    assert rows == [(0.075, 0.335, -P / 2, 0), (0.365, 0, 0, 0), (0.090, 0, -P / 2, -P), (0, 0.405, P / 2, 0),
                    (0, 0, -P / 2, 0), (0, 0, 0, -P)]
    np.testing.assert_array_equal(viper850.CHAIN.tool[:3, 3], [0, 0, 0.1816])


def test_jaco2_tables_are_kinovas() -> None:
    # Kinova j2s7s300 (SPEC section 3): lengths, continuous J1/3/5/7, J2 47-313, J4 30-330, J6 65-295 deg,
    # 36 deg/s on J1-J4 and 48 deg/s on J5-J7; the paper's hand-eye offset (2.6, 7.5, -11.8) mm.
    assert (jaco2.D1, jaco2.D2, jaco2.D3, jaco2.D4, jaco2.D5, jaco2.D6, jaco2.D7, jaco2.E2) == (
        0.2755, 0.205, 0.205, 0.2073, 0.1038, 0.1038, 0.160, 0.0098)
    lo, hi = jaco2.MODEL.limits("hardware")
    assert np.isinf(lo[[0, 2, 4, 6]]).all() and np.isinf(hi[[0, 2, 4, 6]]).all()
    assert np.degrees(lo[[1, 3, 5]]).tolist() == pytest.approx([47, 30, 65], abs=1e-12)
    assert np.degrees(hi[[1, 3, 5]]).tolist() == pytest.approx([313, 330, 295], abs=1e-12)
    assert np.degrees(jaco2.MODEL.qdot_max).tolist() == pytest.approx([36] * 4 + [48] * 3, abs=1e-12)
    np.testing.assert_allclose(jaco2.GMC[:3, 3], [0.0026, 0.0075, -0.0118], atol=0)
    assert jaco2.MODEL.intrinsics_640 == (615.0, 615.0, 320.0, 240.0)


# -- robot.model selects the model, independently of the transport ------------------------


def _cfg(*sets: str) -> RunConfig:
    return load_config(None, ["record.enabled=false", *sets])


@pytest.mark.parametrize(("driver", "model", "n"), [
    ("viper850-sim", None, 6), ("jaco2-sim", None, 7), ("gen3-sim", None, 7), ("gen3-6dof-sim", None, 6),
    ("sim", None, 6), ("sim", "gen3", 7), ("sim", "gen3-6dof", 6), ("gen3-sim", "gen3", 7),
])
def test_sim_driver_simulates_the_selected_model(driver: str, model: str | None, n: int) -> None:
    sets = [f"driver={driver}"] + ([f"robot.model={model}"] if model else [])
    drv = make_sim(_cfg(*sets))
    try:
        assert isinstance(drv, SimDriver)
        want = model or SIM_DRIVER_MODELS.get(driver, "viper850")
        assert drv.model is get_model(want)
        assert drv.info.n_joints == n == drv.read().q.size
        assert drv.info.name == (driver if driver != "sim" else f"{want}-sim")
    finally:
        drv.close()


@pytest.mark.parametrize(("sets", "message"), [
    (["driver=viper850-sim", "robot.model=gen3"], "robot.model: gen3 contradicts driver viper850-sim"),
    (["driver=jaco2-sim", "robot.joint_limits=simulator"], "robot.joint_limits: model jaco2 has no 'simulator'"),
    (["driver=gen3-sim", "robot.q0=[0, 0, 0, 0, 0, 0]"], "robot.q0: model gen3 has 7 joints, got 6 values"),
    (["driver=sim", "robot.model=gen3-6dof", "robot.speed_limit=[1, 1]"], "robot.speed_limit: model gen3-6dof"),
])
def test_contradictions_are_config_errors(sets: list[str], message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace("[", r"\[")):
        make_sim(_cfg(*sets))


def test_cli_refuses_a_model_contradicting_the_driver_in_one_line() -> None:
    r = spjctl("run", "--driver", "viper850-sim", "--set", "robot.model=gen3", "--no-record")
    assert r.returncode == 2
    assert "robot.model: gen3 contradicts driver viper850-sim" in one_line(r.stderr)
    r = spjctl("run", "--set", "robot.model=ur5", "--no-record")
    assert r.returncode == 2 and "robot.model" in r.stderr and "Traceback" not in r.stderr


def test_a_damaged_or_missing_urdf_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import drivers.sim as sim
    import drivers.urdf_gen as urdf_gen

    model = get_model("gen3-6dof")
    monkeypatch.setattr(urdf_gen, "URDF_DIR", tmp_path)
    monkeypatch.setattr(sim, "_CHECKED", {})
    cfg = _cfg("driver=gen3-6dof-sim")
    with pytest.raises(ConfigError, match="cannot read the URDF of model gen3-6dof"):
        make_sim(cfg)
    (tmp_path / model.urdf_file).write_text("garbage")
    with pytest.raises(ConfigError, match=r"not the URDF model gen3-6dof generates .* python -m drivers\.urdf_gen"):
        make_sim(cfg)
    (tmp_path / model.urdf_file).write_text(urdf_gen.urdf_text(model))
    drv = make_sim(cfg)
    assert drv.read().q.size == 6
    drv.arm.disconnect()  # not back to the per-process pool: its URDF path is this test's
