"""Open-loop replay and resim, step by step, on a real 12-iteration run edited in memory.

One short run is recorded (a real log, read back with spjctl's reader); each test edits a
deep copy of what was read (a message field, a metadata entry) and replays it with
:func:`spjctl.replay.replay_data`, so the expected counts, steps and error lines follow from
the edit by hand: the run has 12 iterations, every one valid with a command, stopped by the
iteration budget.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import log_helpers
import numpy as np
import orjson
import pytest

from spjctl.config import ConfigError, load_config
from spjctl.episode import run_episode
from spjctl.record import T_CMD, T_EVENT, T_OBS, LogData, LogError, PartialLogError, read_log
from spjctl.replay import (
    check_tolerance,
    command_diff,
    controller_from_log,
    log_config,
    replay,
    replay_data,
    resim,
    resim_config,
    resim_data,
)

N = 12


@pytest.fixture(scope="module")
def run12(tmp_path_factory: pytest.TempPathFactory) -> LogData:
    p = tmp_path_factory.mktemp("replay") / "r12.mcap"
    res, _ = run_episode(load_config(None, [f"loop.max_iterations={N}"]), p)
    assert res.reason == "budget" and res.metrics.iterations == N
    data = read_log(p, {T_OBS, T_CMD, T_EVENT})
    assert len(data.topic(T_OBS)) == len(data.topic(T_CMD)) == N
    return data


@pytest.fixture
def log(run12: LogData) -> LogData:
    return copy.deepcopy(run12)


def _set_config(data: LogData, edit: dict) -> None:
    cfg = orjson.loads(data.metadata["spjctl"]["config"])
    for dotted, value in edit.items():
        *parents, leaf = dotted.split(".")
        node = cfg
        for p in parents:
            node = node[p]
        node[leaf] = value
    data.metadata["spjctl"]["config"] = orjson.dumps(cfg).decode()


# -- the comparison, hand-made arrays -------------------------------------------------------------
def test_command_diff_hand_cases() -> None:
    a = np.array([0.5, -1.0, 2.0])
    assert command_diff(a, np.array([0.5, -1.25, 2.0])) == 0.25
    assert command_diff(a, a.copy()) == 0.0
    # a command version 2 left out of the log (non-finite when recorded): matched only by a non-finite one
    assert command_diff(a, None) == math.inf
    assert command_diff(np.array([0.5, math.nan, 2.0]), None) == 0.0
    # non-finite entries match the same non-finite entries in the same places only
    nan = np.array([math.nan, 1.0, math.inf])
    assert command_diff(nan, nan.copy()) == 0.0
    assert command_diff(a, np.array([0.5, math.nan, 2.0])) == math.inf
    assert command_diff(np.array([math.nan, 1.0, 2.0]), np.array([1.0, math.nan, 2.0])) == math.inf


@pytest.mark.parametrize("tol", [-1.0, -1e-300, math.nan, math.inf, -math.inf])
def test_tolerance_must_be_finite_and_not_negative(tol: float) -> None:
    with pytest.raises(ValueError, match="--tolerance must be a finite number >= 0"):
        check_tolerance(tol)
    check_tolerance(0.0)
    check_tolerance(1e-9)


# -- replay: counts, and the step where a mismatch is ---------------------------------------------
def test_the_run_replays_exactly(log: LogData) -> None:
    rep = replay_data(log)
    assert (rep.steps, rep.max_diff, rep.first_mismatch, rep.ok) == (N, 0.0, None, True)


def test_a_changed_command_is_caught_at_its_step(log: LogData) -> None:
    log.topic(T_CMD)[7]["qdot_cmd"][2] += 3e-9
    log.topic(T_CMD)[9]["qdot_cmd"][0] -= 5e-9
    rep = replay_data(log)
    assert rep.steps == N and rep.first_mismatch == 7 and not rep.ok
    assert rep.max_diff == pytest.approx(5e-9, rel=1e-6)
    # a tolerance between the two changes: only step 9 is off
    rep = replay_data(log, tolerance=4e-9)
    assert rep.first_mismatch == 9 and rep.tolerance == 4e-9
    assert replay_data(log, tolerance=5e-8).ok


def test_a_command_left_out_as_non_finite_is_a_mismatch(log: LogData) -> None:
    # version 2 leaves a non-finite command out ("unset", read back as None): the controller's is finite
    log.topic(T_CMD)[4]["qdot_cmd"] = None
    rep = replay_data(log)
    assert rep.steps == N and rep.first_mismatch == 4 and rep.max_diff == math.inf


def test_a_non_finite_recorded_entry_is_a_mismatch(log: LogData) -> None:
    log.topic(T_CMD)[5]["qdot_cmd"][1] = math.nan  # a version-1 log wrote NaN as null
    rep = replay_data(log)
    assert rep.first_mismatch == 5 and rep.max_diff == math.inf


def test_held_steps_are_skipped_and_the_rest_still_replayed(log: LogData) -> None:
    obs = log.topic(T_OBS)
    obs[2]["valid"] = False  # features lost, pose kept: held
    obs[3]["eJe"] = None  # no Jacobian: held
    del obs[6]["valid"]  # no validity recorded: not a step the controller ran
    # the held steps' recorded commands would not match: they are not compared
    for k in (2, 3, 6):
        log.topic(T_CMD)[k]["qdot_cmd"] = [9.0] * 6
    rep = replay_data(log)
    assert (rep.steps, rep.first_mismatch, rep.max_diff) == (N - 3, None, 0.0)


def test_a_log_ending_between_observation_and_command_stops_there(log: LogData) -> None:
    del log.topic(T_CMD)[8:]
    rep = replay_data(log, allow_partial=True)
    assert rep.steps == 8 and rep.ok


def test_a_pose_left_out_is_not_a_malformed_record(log: LogData) -> None:
    log.messages[T_OBS][3]["cMo"] = None  # a step without a pose estimate: the controller runs without
    assert replay_data(log).steps == N


def test_replay_and_resim_of_files_refuse_partial_and_default_to_exact(run12: LogData, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    raw = run12.path.read_bytes()
    cut.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(PartialLogError, match=f"^partial log: {cut}: "):
        replay(cut)
    whole = [c for c in log_helpers.chunks(run12.path) if c.end <= len(raw) // 2]  # the chunks kept
    obs = {m["k"] for c in whole for t, _, m in c.messages if t == T_OBS}
    cmds = {m["k"] for c in whole for t, _, m in c.messages if t == T_CMD}
    assert replay(cut, allow_partial=True).steps == len(obs & cmds)

    def nudge(topic: str, m: dict) -> dict:
        if topic == T_OBS and m["k"] == 6:
            m["q"][1] += 0.5
        if topic == T_CMD and m["k"] == 7:
            m["qdot_cmd"][0] += 0.5
        return m

    moved = tmp_path / "moved.mcap"
    log_helpers.rewrite(run12.path, moved, nudge)
    assert replay(moved).first_mismatch == 7  # the default tolerance is 0
    assert resim(moved).first_mismatch == 6


def test_a_partial_log_needs_allow_partial(log: LogData) -> None:
    log.problems.append(f"{log.path}: damaged chunk at byte 99")
    with pytest.raises(PartialLogError, match=r"^partial log: .*damaged chunk at byte 99$"):
        replay_data(log)
    assert replay_data(log, allow_partial=True).steps == N


def test_a_newer_schema_version_is_refused(log: LogData) -> None:
    log.metadata["spjctl"]["schema_version"] = "99"
    with pytest.raises(LogError, match="upgrade spjctl"):
        replay_data(log)


# -- malformed records: one error naming the record -----------------------------------------------
def test_a_command_that_is_not_a_mapping(log: LogData) -> None:
    log.messages[T_CMD][3] = [1, 2]
    with pytest.raises(LogError) as e:
        replay_data(log)
    assert str(e.value).startswith(f"{log.path}: {T_CMD} messages: malformed (AttributeError: ")


def test_an_iteration_number_that_is_not_one(log: LogData) -> None:
    log.messages[T_CMD][3]["k"] = "3x"
    with pytest.raises(LogError) as e:
        replay_data(log)
    assert str(e.value) == f"{log.path}: {T_CMD} message: field k is '3x', not an iteration number"
    log.messages[T_CMD][3]["k"] = 3
    log.messages[T_OBS][5]["k"] = True  # a bool is not an iteration number either
    with pytest.raises(LogError, match=f"{T_OBS} message: field k is 'True', not an iteration number"):
        replay_data(log)


def test_an_observation_that_is_not_a_mapping_is_named_by_its_index(log: LogData) -> None:
    log.messages[T_OBS][2] = [0, 1]
    with pytest.raises(LogError) as e:
        replay_data(log)
    assert str(e.value).startswith(
        f"{log.path}: {T_OBS} message 2 (k = None) or its {T_CMD}: malformed (AttributeError: ")


def test_features_the_controller_refuses_are_named_by_step(log: LogData) -> None:
    log.messages[T_OBS][3]["s"][0] = math.nan
    with pytest.raises(LogError) as e:
        replay_data(log)
    assert str(e.value).startswith(f"{log.path}: {T_OBS} message 3 (k = 3) or its {T_CMD}: malformed (LinAlgError")


@pytest.mark.parametrize(
    ("key", "value", "line"),
    [
        ("q", None, "field q missing"),
        ("eJe", [0.0] * 35, "field eJe malformed (cannot reshape array of size 35 into shape (6,6))"),
        ("Z", ["a"], "field Z malformed (could not convert string to float: 'a')"),
        ("cMo", [1.0] * 15, "field cMo malformed (cannot reshape array of size 15 into shape (4,4))"),
    ],
)
def test_a_bad_observation_field_is_named(log: LogData, key: str, value: object, line: str) -> None:
    log.messages[T_OBS][4][key] = value
    with pytest.raises(LogError) as e:
        replay_data(log)
    assert str(e.value) == f"{log.path}: {T_OBS} message k=4: {line}"


def test_a_command_of_the_wrong_length_is_named(log: LogData) -> None:
    log.messages[T_CMD][4]["qdot_cmd"] = [0.0] * 5
    with pytest.raises(LogError) as e:
        replay_data(log)
    assert str(e.value) == f"{log.path}: {T_CMD} for {T_OBS} message k=4: field qdot_cmd has 5 values, not 6"


def test_a_long_k_or_reason_is_cut_in_the_error(log: LogData) -> None:
    log.messages[T_CMD][3]["k"] = "7" * 30
    with pytest.raises(LogError) as e:
        replay_data(log)
    assert str(e.value) == f"{log.path}: {T_CMD} message: field k is '{'7' * 20}', not an iteration number"
    log.messages[T_CMD][3]["k"] = 3
    log.metadata["driver_info"]["n_joints"] = "x" * 200
    with pytest.raises(LogError) as e:
        replay_data(log)
    why = "invalid literal for int() with base 10: '" + "x" * 200 + "'"
    assert str(e.value) == f"{log.path}: metadata driver_info.n_joints: malformed ({why[:120]})"


def test_an_observation_error_names_its_k_clipped(log: LogData) -> None:
    big = 10**40  # an iteration number (an int), 41 digits
    log.messages[T_OBS][4]["k"] = big
    log.messages[T_CMD][4]["k"] = big
    log.messages[T_OBS][4]["s"][0] = math.nan
    with pytest.raises(LogError) as e:
        replay_data(log)
    assert str(e.value).startswith(f"{log.path}: {T_OBS} message 4 (k = {str(big)[:27]}...) or its {T_CMD}: malformed")


def test_an_overlong_k_is_clipped_in_the_error(log: LogData) -> None:
    log.messages[T_OBS][4]["k"] = 10**40  # an int: an iteration number, but no command has it
    log.messages[T_CMD][4]["k"] = 10**40
    log.messages[T_CMD][4]["qdot_cmd"] = [0.0]
    with pytest.raises(LogError) as e:
        replay_data(log)
    assert str(e.value) == (f"{log.path}: {T_CMD} for {T_OBS} message k={10**40}: field qdot_cmd has 1 values, "
                            "not 6")
    log.messages[T_CMD][4]["qdot_cmd"] = ["x"] * 6
    with pytest.raises(LogError) as e:
        replay_data(log)
    # the where-part of a field's error keeps 20 characters of k
    assert str(e.value).startswith(f"{log.path}: {T_CMD} for {T_OBS} message k={str(10**40)[:20]}: field qdot_cmd")


# -- the recorded config and driver facts ----------------------------------------------------------
def test_a_config_that_is_not_a_config(log: LogData) -> None:
    _set_config(log, {"controller": 5})
    with pytest.raises(LogError) as e:
        log_config(log)
    assert str(e.value).startswith(f"{log.path}: metadata spjctl.config: malformed (AttributeError: ")


def test_open_loop_replay_needs_no_driver(log: LogData) -> None:
    """A log from a driver this install does not have still replays (its model is not checked)."""
    _set_config(log, {"driver": "an-arm-not-installed-here"})
    assert log_config(log).driver == "an-arm-not-installed-here"
    assert replay_data(log).ok
    with pytest.raises(ConfigError, match="unknown driver"):
        log_config(log, check_driver=True)


@pytest.mark.parametrize(
    ("tie_break", "rule"),
    [
        ({"kappa": 0.05, "band_deg": 0.25}, "band"),  # recorded before issue 13: the rule it ran
        ({"kappa": 0.05, "tol": 1e-12}, "ties"),
        ({"kappa": 0.05, "rule": "ties"}, "ties"),
        ({"kappa": 0.05, "tol": 1e-12, "rule": "band"}, "band"),
    ],
)
def test_the_tie_break_rule_of_an_old_log(log: LogData, tie_break: dict, rule: str) -> None:
    _set_config(log, {"controller.tie_break": tie_break})
    assert log_config(log).controller.tie_break.rule == rule


def test_the_controller_is_rebuilt_from_the_driver_facts(log: LogData) -> None:
    di = log.metadata["driver_info"]
    ctrl = controller_from_log(log, log_config(log))
    assert ctrl.n_joints == 6 and ctrl.tie_joint == 5
    lo, hi = ctrl.tie.q_limits
    assert lo.tolist() == orjson.loads(di["q_min"]) and hi.tolist() == orjson.loads(di["q_max"])
    assert ctrl.tie.kinematics is not None and ctrl.tie.noise == 0.0
    q = np.array([0.1, -1.2, 2.9, 0.3, 1.4, 0.2])
    from spjctl.kinematics import chain_from_dict

    assert np.array_equal(ctrl.tie.kinematics.fMe(q), chain_from_dict(orjson.loads(di["kinematics"])).fMe(q))
    # a continuous joint's limits are recorded as null: -inf / +inf
    di["q_min"] = "[null,-1,-1,-1,-1,null]"
    di["q_max"] = "[1,1,1,1,1,null]"
    di["feature_noise"] = "0.002"
    di["s_star"] = "[0.1,0.1,-0.1,0.1,-0.1,-0.1,0.1,-0.1]"
    ctrl = controller_from_log(log, log_config(log))
    assert ctrl.tie.q_limits[0].tolist() == [-math.inf, -1, -1, -1, -1, -math.inf]
    assert ctrl.tie.q_limits[1].tolist() == [1, 1, 1, 1, 1, math.inf]
    assert ctrl.tie.noise == pytest.approx(3.0 * 0.002 / math.sqrt(8), rel=1e-15)
    assert ctrl.s_star.tolist() == [[0.1, 0.1], [-0.1, 0.1], [-0.1, -0.1], [0.1, -0.1]]
    # one of the two limits alone is no limits
    del di["q_max"]
    assert controller_from_log(log, log_config(log)).tie.q_limits is None
    for key in ("q_min", "kinematics", "feature_noise", "s_star"):
        del di[key]
    ctrl = controller_from_log(log, log_config(log))
    assert ctrl.tie.q_limits is None and ctrl.tie.kinematics is None and ctrl.tie.noise == 0.0
    assert ctrl.s_star.shape == (4, 2) and ctrl.s_star.tolist() != [[0.1, 0.1], [-0.1, 0.1], [-0.1, -0.1], [0.1, -0.1]]


@pytest.mark.parametrize(
    ("key", "value", "line"),
    [
        ("n_joints", None, "metadata driver_info.n_joints: missing"),
        ("n_joints", "six", "metadata driver_info.n_joints: malformed (invalid literal for int() with base 10: 'six')"),
        ("eMc", "[1, 0]", "metadata driver_info.eMc: malformed (cannot reshape array of size 2 into shape (4,4))"),
        ("s_star", "[0.1, 0.2, 0.3]", "metadata driver_info.s_star: malformed (cannot reshape array of size 3 into "
                                      "shape (2))"),
        ("roll_joint", "[5]", "metadata driver_info.roll_joint: malformed (int() argument must be a string, a "
                              "bytes-like object or a real number, not 'list')"),
    ],
)
def test_a_bad_driver_fact_is_named(log: LogData, key: str, value: str | None, line: str) -> None:
    di = log.metadata["driver_info"]
    if value is None:
        del di[key]
    else:
        di[key] = value
    if key == "roll_joint":
        di[key] = orjson.loads(value)  # metadata values are strings; a hand-made log may not be
    with pytest.raises(LogError) as e:
        controller_from_log(log, log_config(log))
    assert str(e.value) == f"{log.path}: {line}"


def test_a_kinematics_record_that_is_not_a_chain(log: LogData) -> None:
    log.metadata["driver_info"]["kinematics"] = "[1, 2]"
    with pytest.raises(LogError) as e:
        controller_from_log(log, log_config(log))
    assert str(e.value).startswith(f"{log.path}: metadata driver_info: malformed (")


# -- resim --------------------------------------------------------------------------------------------
def test_resim_takes_no_path_from_the_log_and_keeps_the_rest(log: LogData) -> None:
    _set_config(log, {"record.path": "/elsewhere/x.mcap", "record.dir": "/elsewhere", "record.enabled": False,
                      "robot.fake.journal": "/elsewhere/journal", "camera.kind": "rendered",
                      "camera.calibration": "/elsewhere/calib.yaml", "camera.device": "/dev/video3"})
    cfg = resim_config(log)
    assert (cfg.record.path, cfg.record.dir, cfg.record.enabled) == (None, ".", True)
    assert cfg.robot.fake.journal is None
    assert (cfg.camera.kind, cfg.camera.calibration, cfg.camera.device) == ("rendered", None, "0")
    assert cfg.loop.max_iterations == N and cfg.driver == "viper850-sim"


@pytest.mark.parametrize(("edit", "fragment"), [
    ({"driver": "kortex"}, "resim runs simulator drivers only; the log names 'kortex'"),
    ({"driver": "kortex-fake"}, "resim runs simulator drivers only; the log names 'kortex-fake'"),
    ({"camera.kind": "opencv", "camera.depth": "desired"},
     "camera.kind: resim runs simulated cameras only (the log names 'opencv')"),
])
def test_resim_refuses_what_is_not_simulated(log: LogData, edit: dict, fragment: str) -> None:
    _set_config(log, edit)
    with pytest.raises(LogError, match=f"^{log.path}: .*" + fragment.replace("(", r"\(").replace(")", r"\)")):
        resim_config(log)


def test_resim_checks_the_config_against_the_driver(log: LogData) -> None:
    _set_config(log, {"robot.q0": [0.0, 0.0]})  # the viper850 has 6 joints
    with pytest.raises(ConfigError, match=r"robot\.q0: model viper850 has 6 joints, got 2 values"):
        resim_config(log)


def test_resim_reproduces_and_catches_a_changed_trajectory(log: LogData, tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    rep = resim_data(copy.deepcopy(log))
    assert rep.ok and (rep.steps_recorded, rep.steps_resim, rep.max_q_diff, rep.max_cmd_diff) == (N, N, 0.0, 0.0)
    assert (rep.reason_recorded, rep.reason_resim, rep.first_mismatch) == ("budget", "budget", None)
    assert list(tmp_path.iterdir()) == []  # the new run's log went to a temporary folder
    log.topic(T_OBS)[5]["q"][0] += 0.5
    log.topic(T_CMD)[8]["qdot_applied"][3] -= 0.25
    rep = resim_data(log)
    assert rep.first_mismatch == 5 and rep.max_q_diff == pytest.approx(0.5, abs=1e-12)
    assert rep.max_cmd_diff == pytest.approx(0.25, abs=1e-12) and not rep.ok
    assert resim_data(log, tolerance=0.6).ok


def test_resim_of_a_shorter_log_without_its_end(log: LogData, tmp_path: Path) -> None:
    del log.topic(T_OBS)[9:]
    del log.topic(T_CMD)[9:]
    log.messages[T_EVENT] = [e for e in log.topic(T_EVENT) if e["kind"] != "end"]
    out = tmp_path / "again.mcap"
    rep = resim_data(log, out_path=out)
    assert (rep.steps_recorded, rep.steps_resim, rep.first_mismatch) == (9, N, None)
    assert rep.reason_recorded is None and rep.reason_resim == "budget" and not rep.ok
    assert len(read_log(out).topic(T_OBS)) == N  # the new run, where asked


def test_resim_refuses_a_newer_schema_version(log: LogData) -> None:
    log.metadata["spjctl"]["schema_version"] = "3"
    with pytest.raises(LogError, match="upgrade spjctl"):
        resim_data(log)
