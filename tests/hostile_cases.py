"""Hostile inputs for tests/test_hostile.py, as plain data (no spjctl imports).

Kept apart from the tests so the same probes can be run against another
checkout of spjctl (the before/after tally of issue 10). Each case:
``(id, yaml_text_or_None, [--set items], expected exit code, fragments the one-line
message must contain)``. The YAML text is written to ``<tmp>/c.yaml`` and
passed as the config; ``{KORTEX}`` prefixes select the Kortex fake.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import orjson

KORTEX = "driver: kortex-fake\n"
JACO = "driver: jaco2-sim\n"

# -- config values: every limit-like number is finite, positive where it must be, bounded ------
CONFIG_VALUES: list[tuple[str, str | None, list[str], int, list[str]]] = [
    # speed limits: negative, NaN, Inf, wrong length, empty, a word
    ("speed_negative_kortex", KORTEX + "robot: {speed_limit: -0.3}\n", [], 2, ["robot.speed_limit"]),
    ("speed_negative_sim", "robot: {speed_limit: -1}\n", [], 2, ["robot.speed_limit"]),
    ("speed_zero", "robot: {speed_limit: 0}\n", [], 2, ["robot.speed_limit"]),
    ("speed_nan", KORTEX + "robot: {speed_limit: .nan}\n", [], 2, ["robot.speed_limit"]),
    ("speed_inf", "robot: {speed_limit: .inf}\n", [], 2, ["robot.speed_limit"]),
    ("speed_nan_in_list", None, ["robot.speed_limit=[0.5, .nan, 0.5, 0.5, 0.5, 0.5]"], 2, ["robot.speed_limit"]),
    ("speed_wrong_length", None, ["robot.speed_limit=[0.5, 0.5, 0.5, 0.5, 0.5]"], 2, ["robot.speed_limit", "6 joints"]),
    ("speed_wrong_length_kortex", KORTEX, ["robot.speed_limit=[0.3, 0.3, 0.3]"], 2, ["robot.speed_limit", "7 joints"]),
    ("speed_empty_list", None, ["robot.speed_limit=[]"], 2, ["robot.speed_limit"]),
    ("speed_word", None, ["robot.speed_limit=fast"], 2, ["robot.speed_limit"]),
    ("speed_bool", None, ["robot.speed_limit=true"], 2, ["robot.speed_limit"]),
    ("speed_huge_int", None, ["robot.speed_limit=" + "9" * 400], 2, ["robot.speed_limit"]),
    # acceleration limits and position margins
    ("accel_negative", None, ["safety.accel_limit=-2"], 2, ["safety.accel_limit"]),
    ("accel_nan", KORTEX, ["safety.accel_limit=.nan"], 2, ["safety.accel_limit"]),
    ("accel_wrong_length", None, ["safety.accel_limit=[1, 2, 3]"], 2, ["safety.accel_limit"]),
    ("margin_negative", KORTEX, ["safety.position_margin_deg=-5"], 2, ["safety.position_margin_deg"]),
    ("margin_nan", KORTEX, ["safety.position_margin_deg=.nan"], 2, ["safety.position_margin_deg"]),
    ("margin_no_room", None, ["robot.joint_limits=simulator", "safety.position_margin_deg=60"], 2,
     ["safety.position_margin_deg", "joint 1"]),
    # loop timing and thresholds
    ("dt_zero", None, ["loop.dt=0"], 2, ["loop.dt"]),
    ("dt_negative", None, ["loop.dt=-0.04"], 2, ["loop.dt"]),
    ("dt_nan", None, ["loop.dt=.nan"], 2, ["loop.dt"]),
    ("dt_inf", None, ["loop.dt=.inf"], 2, ["loop.dt"]),
    ("dt_1e400", None, ["loop.dt=1e400"], 2, ["loop.dt"]),
    ("dt_denormal", None, ["loop.dt=1e-300"], 2, ["loop.dt"]),
    ("deadline_factor_one", KORTEX, ["loop.deadline_factor=1"], 2, ["loop.deadline_factor"]),
    ("deadline_factor_inf", KORTEX, ["loop.deadline_factor=.inf"], 2, ["loop.deadline_factor"]),
    ("iterations_zero", None, ["loop.max_iterations=0"], 2, ["loop.max_iterations"]),
    ("iterations_beyond_64_bits", None, ["loop.max_iterations=" + str(2**70)], 2, ["loop.max_iterations"]),
    ("threshold_negative", None, ["loop.threshold=-1"], 2, ["loop.threshold"]),
    ("threshold_nan", None, ["loop.threshold=.nan"], 2, ["loop.threshold"]),
    ("divergence_inf", None, ["loop.divergence_factor=.inf"], 2, ["loop.divergence_factor"]),
    # gains and the switching law
    ("lam0_negative", None, ["controller.gain.lam0=-3"], 2, ["controller.gain.lam0"]),
    ("lam0_nan", None, ["controller.gain.lam0=.nan"], 2, ["controller.gain.lam0"]),
    ("lam_inf_zero", None, ["controller.gain.lam_inf=0"], 2, ["controller.gain.lam_inf"]),
    ("slope0_negative", None, ["controller.gain.slope0=-1"], 2, ["controller.gain.slope0"]),
    ("lam_inf_value", None, ["controller.gain.lam=.inf"], 2, ["controller.gain.lam"]),
    ("alpha_zero", None, ["controller.alpha=0"], 2, ["controller.alpha"]),
    ("epsilon_above_180", None, ["controller.epsilon_deg=200"], 2, ["controller.epsilon_deg"]),
    ("epsilon_nan", None, ["controller.epsilon_deg=.nan"], 2, ["controller.epsilon_deg"]),
    ("hysteresis_negative", None, ["controller.hysteresis_deg=-1"], 2, ["controller.hysteresis_deg"]),
    ("kappa_inf", None, ["controller.tie_break.kappa=.inf"], 2, ["controller.tie_break.kappa"]),
    # the part Jacobian (20): not empty, on joints the arm has, a non-zero finite sensitivity
    ("pj_empty", None, ["controller.part_jacobian=[]"], 2, ["controller.part_jacobian"]),
    ("pj_joint_7_on_viper", None, ["controller.part_jacobian=[{joint: 7}]"], 2,
     ["controller.part_jacobian.0.joint", "1..6"]),
    ("pj_joint_8_on_jaco", JACO, ["controller.part_jacobian=[{joint: 8}]"], 2,
     ["controller.part_jacobian.0.joint", "1..7"]),
    ("pj_joint_zero", None, ["controller.part_jacobian=[{joint: 0}]"], 2, ["controller.part_jacobian.0.joint"]),
    ("pj_value_zero", None, ["controller.part_jacobian=[{joint: 6, value: 0}]"], 2,
     ["controller.part_jacobian.0.value"]),
    ("pj_value_nan", None, ["controller.part_jacobian=[{joint: 6, value: .nan}]"], 2,
     ["controller.part_jacobian.0.value"]),
    ("pj_bad_axis", None, ["controller.part_jacobian=[{joint: 6, axis: wq}]"], 2,
     ["controller.part_jacobian.0.axis"]),
    # target, scenario, camera
    ("half_size_zero", None, ["target.half_size=0"], 2, ["target.half_size"]),
    ("depth_negative", None, ["target.desired_depth=-1"], 2, ["target.desired_depth"]),
    ("depth_inf", None, ["target.desired_depth=.inf"], 2, ["target.desired_depth"]),
    ("depth_denormal", None, ["target.desired_depth=1e-300"], 2, ["target.desired_depth"]),
    ("roll_nan", None, ["scenario.roll_deg=.nan"], 2, ["scenario.roll_deg"]),
    ("translation_inf", None, ["scenario.translation=[0, .inf, 0]"], 2, ["scenario.translation.1"]),
    ("translation_short", None, ["scenario.translation=[0, 0]"], 2, ["scenario.translation"]),
    ("width_zero", None, ["camera.width=0"], 2, ["camera.width"]),
    ("width_huge", None, ["camera.width=1000000"], 2, ["camera.width"]),
    ("px_negative", None, ["camera.px=-868"], 2, ["camera.px"]),
    ("px_nan", None, ["camera.px=.nan"], 2, ["camera.px"]),
    ("px_overflow", None, ["camera.px=1e300"], 2, ["camera.px"]),
    ("u0_inf", None, ["camera.u0=.inf"], 2, ["camera.u0"]),
    ("noise_negative", None, ["camera.noise_px=-1"], 2, ["camera.noise_px"]),
    ("noise_nan", None, ["camera.noise_px=.nan"], 2, ["camera.noise_px"]),
    ("hold_frames_negative", None, ["camera.hold_frames=-1"], 2, ["camera.hold_frames"]),
    ("device_negative", None, ["camera.device=-1"], 2, ["camera.device"]),
    # joints: q0 of the right length, finite, inside the limits
    ("q0_short", None, ["robot.q0=[0, 0]"], 2, ["robot.q0", "6 joints"]),
    ("q0_nan", None, ["robot.q0=[0, -1.5708, 3.1416, 0, 1.5708, .nan]"], 2, ["robot.q0"]),
    ("q0_outside_limits", None, ["robot.q0=[10, -1.5708, 3.1416, 0, 1.5708, 0]"], 2, ["robot.q0.0", "limits"]),
    ("q0_outside_simulator_limits", None,
     ["robot.joint_limits=simulator", "robot.q0=[1.5, -1.5708, 3.1416, 0, 1.5708, 0]"], 2, ["robot.q0.0"]),
    ("q0_outside_gen3_j2_kortex", KORTEX, ["robot.q0=[0, 2.5, 3.1416, -2.27, 0, 0.96, 1.57]"], 2, ["robot.q0.1"]),
    ("q0_outside_jaco_j2_kortex", KORTEX, ["robot.model=jaco2", "robot.q0=[2.2, 0.1, 0, 4.75, 0, 1.68, 4.06]"], 2,
     ["robot.q0.1"]),
    ("kortex_unknown_model", KORTEX, ["robot.model=ur5"], 2, ["robot.model"]),
    ("q0_empty", None, ["robot.q0=[]"], 2, ["robot.q0"]),
    # the Kortex connection and the fake's faults
    ("port_zero", KORTEX, ["robot.port=0"], 2, ["robot.port"]),
    ("port_above_65535", KORTEX, ["robot.port=70000"], 2, ["robot.port"]),
    ("port_beyond_64_bits", KORTEX, ["robot.port=" + str(2**70)], 2, ["robot.port"]),
    ("session_timeout_zero", KORTEX, ["robot.session_timeout_ms=0"], 2, ["robot.session_timeout_ms"]),
    ("session_timeout_beyond_64_bits", KORTEX, ["robot.session_timeout_ms=" + str(2**64)], 2,
     ["robot.session_timeout_ms"]),
    ("connection_timeout_negative", KORTEX, ["robot.connection_timeout_ms=-1"], 2, ["robot.connection_timeout_ms"]),
    ("ip_with_space", KORTEX, ["robot.ip=not an ip"], 2, ["robot.ip"]),
    ("ip_empty", KORTEX, ["robot.ip=''"], 2, ["robot.ip"]),
    ("ip_number", KORTEX, ["robot.ip=12"], 2, ["robot.ip"]),
    ("fake_actuators_zero", KORTEX, ["robot.fake.actuators=0"], 2, ["robot.fake.actuators"]),
    ("fake_fault_negative", KORTEX, ["robot.fake.fault_at_s=-1"], 2, ["robot.fake.fault_at_s"]),
    ("fake_fault_nan", KORTEX, ["robot.fake.fault_at_s=.nan"], 2, ["robot.fake.fault_at_s"]),
    ("fake_delay_inf", KORTEX, ["robot.fake.delay_s=.inf"], 2, ["robot.fake.delay_s"]),
    # everything else that is a number
    ("seed_negative", None, ["seed=-1"], 2, ["seed"]),
    ("seed_beyond_64_bits", None, ["seed=" + str(2**70)], 2, ["seed"]),
    ("flush_period_zero", None, ["record.flush_period_s=0"], 2, ["record.flush_period_s"]),
    ("image_every_negative", None, ["record.image_every=-1"], 2, ["record.image_every"]),
    ("feedback_factor_nan", None, ["safety.feedback_speed_factor=.nan"], 2, ["safety.feedback_speed_factor"]),
    ("stop_attempts_zero", None, ["safety.stop_attempts=0"], 2, ["safety.stop_attempts"]),
    ("driver_unknown", None, ["driver=nosuch"], 2, ["driver", "unknown driver"]),
    ("driver_empty", None, ["driver=''"], 2, ["driver"]),
]

# -- the file and the --set syntax ----------------------------------------------------------------
# Alias bomb: 9 levels of 9 aliases each = 9^9 (387 million) leaves from ~1 KB of YAML.
ALIAS_BOMB = "a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1]\n" + "".join(
    f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join(['*' + chr(97 + i)] * 9)}]\n" for i in range(8)
) + "robot:\n  q0: *i\n"

#: The same bomb as one flow-style --set value: [&a [1 x 9], &b [*a x 9], ..., &i [*h x 9]].
SET_BOMB = "[" + ", ".join(
    ["&a [" + ", ".join(["1"] * 9) + "]"]
    + [f"&{chr(98 + i)} [{', '.join(['*' + chr(97 + i)] * 9)}]" for i in range(8)]
) + "]"

CONFIG_FILES: list[tuple[str, bytes, list[str], int, list[str]]] = [
    ("not_utf8", b"loop:\n  dt: 0.04 \xff\xfe\n", [], 2, ["c.yaml", "UTF-8"]),
    ("latin1_comment", "# caf\u00e9 r\u00f4le\nloop: {dt: 0.04}\n".encode("latin-1"), [], 2, ["c.yaml", "UTF-8"]),
    ("nul_bytes", b"\x00\x01\x02\x03", [], 2, ["c.yaml"]),
    ("bad_yaml", b"loop: {dt: 0.04\n", [], 2, ["c.yaml", "YAML"]),
    ("tab_indent", b"loop:\n\tdt: 0.04\n", [], 2, ["c.yaml", "YAML"]),
    ("root_list", b"- 1\n- 2\n", [], 2, ["c.yaml", "mapping"]),
    ("root_scalar", b"42\n", [], 2, ["c.yaml", "mapping"]),
    ("unknown_field", b"loop: {dtt: 0.04}\n", [], 2, ["c.yaml", "loop.dtt", "unknown field"]),
    ("section_is_scalar", b"loop: 3\n", [], 2, ["c.yaml", "loop"]),
    ("numeric_key", b"1: 2\n", [], 2, ["c.yaml"]),
    ("python_tag", b"loop: !!python/object/apply:os.system ['true']\n", [], 2, ["c.yaml", "YAML"]),
    ("alias_bomb", ALIAS_BOMB.encode(), [], 2, ["c.yaml", "aliases"]),
    # the same with the whole expansion as the first invalid value (before: 60 s and 2.5 GB, capped)
    ("alias_bomb_first_error", ALIAS_BOMB.replace("q0: *i", "q0: [*i]").encode(), [], 2, ["c.yaml", "aliases"]),
    ("recursive_alias", b"robot:\n  q0: &x [1, *x]\n", [], 2, ["c.yaml", "itself"]),
    ("deep_nesting", b"a: " + b"[" * 5000 + b"]" * 5000 + b"\n", [], 2, ["c.yaml"]),
    ("huge_int_literal", b"seed: " + b"9" * 5000 + b"\n", [], 2, ["c.yaml"]),
    ("too_large", b"# " + b"x" * (2 << 20) + b"\n", [], 2, ["c.yaml"]),
    ("date_value", b"loop: {dt: 2024-01-01}\n", [], 2, ["c.yaml", "loop.dt"]),
    ("bad_set_yaml", b"", ["robot.q0=[0, 0"], 2, ["--set robot.q0", "YAML"]),
    ("set_without_equals", b"", ["robot.q0"], 2, ["--set", "FIELD=VALUE"]),
    ("set_empty_field", b"", ["=1"], 2, ["--set"]),
    ("set_double_dot", b"", ["robot..q0=1"], 2, ["--set"]),
    ("set_alias_bomb", b"", ["robot.q0=" + SET_BOMB], 2, ["--set robot.q0", "aliases"]),
    ("set_python_tag", b"", ["loop.dt=!!python/name:os.system"], 2, ["--set loop.dt", "YAML"]),
]


# -- logs that lie: edits of a good log's JSON messages and metadata (the official mcap library) ------
def _rewrite(src: Path, dst: Path, msg: Callable[[str, dict], Any] | None = None,
             meta: Callable[[str, dict], dict | None] | None = None) -> Path:
    """Copy an MCAP log with the official ``mcap`` library, editing JSON messages or metadata."""
    from mcap.reader import make_reader  # imported here: only the log cases need it
    from mcap.writer import Writer

    with open(src, "rb") as f, open(dst, "wb") as g:
        rd = make_reader(f)
        w = Writer(g)
        w.start()
        schemas: dict[int, int] = {}
        chans: dict[int, int] = {}
        for m in rd.iter_metadata():
            data = dict(m.metadata) if meta is None else meta(m.name, dict(m.metadata))
            if data is not None:
                w.add_metadata(m.name, data)
        for schema, channel, message in rd.iter_messages():
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in chans:
                chans[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding, schemas.get(channel.schema_id, 0)
                )
            payload = message.data
            if msg is not None:
                new = msg(channel.topic, orjson.loads(payload))
                if new is _DROP:
                    continue
                payload = orjson.dumps(new, option=orjson.OPT_SERIALIZE_NUMPY) if not isinstance(new, bytes) else new
            w.add_message(chans[channel.id], message.log_time, payload, message.publish_time, message.sequence)
        w.finish()
    return dst


_DROP = object()


def _end(edit: Callable[[dict], Any]) -> Callable[[str, dict], Any]:
    def f(topic: str, m: dict) -> Any:
        if topic == "/spjctl/events" and m.get("kind") == "end":
            return edit(m)
        return m
    return f


def _obs(edit: Callable[[dict], Any], k: int = 3) -> Callable[[str, dict], Any]:
    def f(topic: str, m: dict) -> Any:
        if topic == "/spjctl/observation" and m.get("k") == k:
            return edit(m)
        return m
    return f


def _cmd(edit: Callable[[dict], Any], k: int = 3) -> Callable[[str, dict], Any]:
    def f(topic: str, m: dict) -> Any:
        if topic == "/spjctl/command" and m.get("k") == k:
            return edit(m)
        return m
    return f


def _set(d: dict, path: str, value: Any) -> dict:
    node = d
    keys = path.split(".")
    for key in keys[:-1]:
        node = node[key]
    if value is _DROP:
        node.pop(keys[-1], None)
    else:
        node[keys[-1]] = value
    return d


def _meta(name: str, key: str, value: Any) -> Callable[[str, dict], dict | None]:
    def f(n: str, m: dict) -> dict | None:
        if n != name:
            return m
        if value is _DROP:
            m.pop(key, None)
        else:
            m[key] = value
        return m
    return f


def _config(edit: Callable[[dict], Any]) -> Callable[[str, dict], dict | None]:
    def f(n: str, m: dict) -> dict | None:
        if n == "spjctl":
            m["config"] = orjson.dumps(edit(orjson.loads(m["config"]))).decode()
        return m
    return f


# (id, message edit, metadata edit, command, expected exit code, fragment of the one line)
MALFORMED_LOGS: list[tuple[str, Any, Any, str, int, str]] = [
    ("end_metrics_missing", _end(lambda m: _set(m, "data.metrics", _DROP)), None, "info", 2, "end event"),
    ("end_metrics_string", _end(lambda m: _set(m, "data.metrics", "lots")), None, "info", 2, "end event"),
    ("end_iterations_string", _end(lambda m: _set(m, "data.metrics.max_qdot_cmd", "fast")), None, "info", 2,
     "end event"),
    ("end_data_list", _end(lambda m: _set(m, "data", [1, 2])), None, "info", 2, "end event"),
    ("end_reason_missing", _end(lambda m: _set(m, "data.reason", _DROP)), None, "info", 2, "end event"),
    ("obs_q_string", _obs(lambda m: _set(m, "q", "not joints")), None, "replay", 2, "/spjctl/observation message"),
    ("obs_q_short", _obs(lambda m: _set(m, "q", [0.0, 1.0])), None, "replay", 2, "/spjctl/observation message"),
    ("obs_s_three_points", _obs(lambda m: _set(m, "s", m["s"][:6])), None, "replay", 2,
     "/spjctl/observation message"),
    ("obs_eJe_wrong_size", _obs(lambda m: _set(m, "eJe", [1.0, 2.0, 3.0])), None, "replay", 2,
     "/spjctl/observation message"),
    ("obs_k_list", _obs(lambda m: _set(m, "k", [3])), None, "replay", 2, "/spjctl/observation message"),
    ("obs_Z_missing", _obs(lambda m: _set(m, "Z", _DROP)), None, "replay", 2, "/spjctl/observation message"),
    ("cmd_k_missing", _cmd(lambda m: _set(m, "k", _DROP)), None, "replay", 2, "/spjctl/command"),
    ("cmd_qdot_string", _cmd(lambda m: _set(m, "qdot_cmd", "x")), None, "replay", 2, "/spjctl/observation message"),
    ("meta_eMc_short", None, _meta("driver_info", "eMc", "[1, 2, 3]"), "replay", 2, "metadata driver_info"),
    ("meta_eMc_not_json", None, _meta("driver_info", "eMc", "{{{"), "replay", 2, "metadata driver_info"),
    ("meta_n_joints_word", None, _meta("driver_info", "n_joints", "six"), "replay", 2, "metadata driver_info"),
    ("meta_roll_joint_missing", None, _meta("driver_info", "roll_joint", _DROP), "replay", 2,
     "metadata driver_info"),
    ("meta_config_not_json", None, _meta("spjctl", "config", "{not json"), "replay", 2, "spjctl.config"),
    ("meta_config_list", None, _meta("spjctl", "config", "[1, 2]"), "replay", 2, "spjctl.config"),
    ("meta_config_bad_value", None, _config(lambda c: _set(c, "loop.dt", -1)), "replay", 2, "loop.dt"),
    ("meta_config_unknown_field", None, _config(lambda c: _set(c, "loop.dtt", 1)), "replay", 2, "loop.dtt"),
]




# -- the Kortex fake's feedback gone wrong (applied to a built driver at iteration 10) -----------------
# A fault takes the driver (drivers.kortex's KortexDriver: .fake, .arm, .read) and changes it in place.
Observation = Any  # spjctl.driver.Observation, a dataclass (edited with dataclasses.replace)
def _jump(deg: float, joint: int = 2) -> Callable[[Any], None]:
    def fault(drv: Any) -> None:
        fake = drv.fake
        with fake._lock:  # the arm's own state, as if the encoder (or its decoding) jumped
            fake._advance()
            fake.q[joint] += deg
    return fault


def _feedback(value: float, joint: int = 3) -> Callable[[Any], None]:
    def fault(drv: Any) -> None:
        inner = drv.arm.positions_deg

        def positions_deg() -> np.ndarray:
            p = inner()
            p[joint] = value  # what RefreshFeedback().actuators[joint].position said
            return p

        drv.arm.positions_deg = positions_deg
    return fault


def _observation(edit: Callable[[Observation], Observation]) -> Callable[[Any], None]:
    def fault(drv: Any) -> None:
        inner = drv.read
        drv.read = lambda: edit(inner())
    return fault


def _corners(n: int) -> Callable[[Observation], Observation]:
    def edit(o: Observation) -> Observation:
        s = np.vstack([o.s, o.s[:1] + 0.01])[:n] if n > len(o.s) else o.s[:n]
        z = np.concatenate([o.Z, o.Z[:1]])[:n] if n > len(o.Z) else o.Z[:n]
        return dataclasses.replace(o, s=s, Z=z)
    return edit


def _nan_corner(o: Observation) -> Observation:
    s = o.s.copy()
    s[2, 0] = np.nan
    return dataclasses.replace(o, s=s)


def _inf_depth(o: Observation) -> Observation:
    z = o.Z.copy()
    z[1] = np.inf
    return dataclasses.replace(o, Z=z)


def _nan_q_lost_tag(o: Observation) -> Observation:
    q = o.q.copy()
    q[0] = np.nan
    return dataclasses.replace(o, q=q, valid=False, reason="tag_not_found")


def _short_q(o: Observation) -> Observation:
    return dataclasses.replace(o, q=o.q[:5])


def _nan_time_and_jump(o: Observation) -> Observation:
    q = o.q.copy()
    q[4] += math.radians(30.0)
    return dataclasses.replace(o, q=q, t=float("nan"))


FEEDBACK_FAULTS: list[tuple[str, Callable[[Any], None], str]] = [
    ("jump_30deg_one_period", _jump(30.0), "feedback_jump"),
    ("jump_minus_45deg_joint_1", _jump(-45.0, 0), "feedback_jump"),
    ("jump_179deg_across_the_wrap", _jump(179.0, 6), "feedback_jump"),
    ("jump_10deg_wrist", _jump(10.0, 5), "feedback_jump"),
    ("position_nan", _feedback(float("nan")), "feedback_nan"),
    ("position_inf", _feedback(float("inf")), "feedback_nan"),
    ("position_minus_inf", _feedback(float("-inf"), 0), "feedback_nan"),
    ("position_1e30", _feedback(1e30), "feedback_jump"),
    ("three_of_four_corners", _observation(_corners(3)), "partial_detection"),
    ("two_of_four_corners", _observation(_corners(2)), "partial_detection"),
    ("five_corners", _observation(_corners(5)), "partial_detection"),
    ("nan_corner", _observation(_nan_corner), "nan"),
    ("inf_depth", _observation(_inf_depth), "nan"),
    ("nan_joint_while_the_tag_is_lost", _observation(_nan_q_lost_tag), "feedback_nan"),
    ("five_joints_of_seven", _observation(_short_q), "feedback_nan"),
    ("jump_with_nan_timestamp", _observation(_nan_time_and_jump), "feedback_jump"),
]


