"""Offline replay of a recorded run (an edge of the system, like recording).

Open-loop replay rebuilds the controller from the log's own config and driver
facts (eMc, joint count, roll joint), feeds it every recorded observation (s,
Z, pose estimate, eJe) and compares each command it computes with the recorded
one. No driver and no simulator are needed. Closed-loop ``resim`` re-runs the
whole episode from the recorded config and seed and compares trajectories.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from spjctl.config import ConfigError, RunConfig, clip, validate
from spjctl.controller import Controller
from spjctl.kinematics import chain_from_dict
from spjctl.record import T_CMD, T_EVENT, T_OBS, LogData, LogError, PartialLogError, read_log
from spjctl.target import Target


@dataclass
class ReplayReport:
    steps: int
    max_diff: float
    first_mismatch: int | None  # iteration k
    tolerance: float

    @property
    def ok(self) -> bool:
        return self.first_mismatch is None


@contextlib.contextmanager
def malformed(where: Callable[[], str]) -> Iterator[None]:
    """A field of the wrong type, shape or absent becomes one LogError naming the record."""
    try:
        yield
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        if isinstance(exc, ConfigError):
            raise
        what = f"missing field {exc}" if isinstance(exc, KeyError) else f"{type(exc).__name__}: {clip(exc)}"
        raise LogError(f"{where()}: malformed ({what})") from None


def log_config(data: LogData, check_driver: bool = False) -> RunConfig:
    """The recorded config (open-loop replay needs no driver: its model is not checked)."""
    with malformed(lambda: f"{data.path}: metadata spjctl.config"):
        raw = data.config
        tb = raw.get("controller", {}).get("tie_break")  # (data.config is a mapping or raised)
        if isinstance(tb, dict) and "tol" not in tb and "rule" not in tb:
            # Recorded before issue 13's tie break: replay with the rule it ran (tie_break.rule "band").
            raw = {**raw, "controller": {**raw["controller"], "tie_break": {**tb, "rule": "band"}}}
    return validate(raw, f"{data.path} (recorded config)", check_driver)


def _bad(data: LogData, where: str, what: str, exc: BaseException | None = None) -> LogError:
    why = f" ({str(exc)[:120]})" if exc is not None else ""
    return LogError(f"{data.path}: {where}: {what}{why}")


def _meta(data: LogData, di: dict[str, str], key: str, parse: Any) -> Any:
    """One driver_info field, parsed, or a LogError naming it."""
    if key not in di:
        raise _bad(data, f"metadata driver_info.{key}", "missing")
    try:
        return parse(di[key])
    except (ValueError, TypeError, orjson.JSONDecodeError) as exc:
        raise _bad(data, f"metadata driver_info.{key}", "malformed", exc) from None


def _json_mat(shape: tuple[int, ...]) -> Any:
    return lambda v: np.asarray(orjson.loads(v), dtype=np.float64).reshape(shape)


def controller_from_log(data: LogData, cfg: RunConfig) -> Controller:
    with malformed(lambda: f"{data.path}: metadata driver_info"):
        return _controller_from_log(data, cfg)


def _controller_from_log(data: LogData, cfg: RunConfig) -> Controller:
    di = data.metadata.get("driver_info")
    if di is None:
        raise LogError(f"{data.path}: no driver_info metadata in this log")
    target = Target(cfg)
    n = _meta(data, di, "n_joints", int)
    eMc = _meta(data, di, "eMc", _json_mat((4, 4)))
    s_star = target.s_star  # unless the camera taught its own (drivers.inject)
    if "s_star" in di:
        s_star = _meta(data, di, "s_star", _json_mat((-1, 2)))
    kin = chain_from_dict(orjson.loads(di["kinematics"])) if "kinematics" in di else None
    limits = None
    if "q_min" in di and "q_max" in di:
        # JSON has no infinity: a continuous joint's limits are recorded as null.
        lo = [-math.inf if v is None else v for v in orjson.loads(di["q_min"])]
        hi = [math.inf if v is None else v for v in orjson.loads(di["q_max"])]
        limits = (np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64))
    noise = float(di["feature_noise"]) if "feature_noise" in di else None
    return Controller(
        cfg.controller, s_star, target.Z_star, target.cdMo, eMc, n, _meta(data, di, "roll_joint", int), kin, limits,
        noise
    )


def _field(data: LogData, topic: str, msg: dict[str, Any], key: str, shape: tuple[int, ...] | None = None,
           optional: bool = False) -> Any:
    """One array field of a recorded message as float64 (None if optional and absent), or a
    LogError naming the topic, the iteration and the field."""
    where = f"{topic} message k={str(msg.get('k'))[:20]}"
    v = msg.get(key)
    if v is None:
        if optional:
            return None
        raise _bad(data, where, f"field {key} missing")
    try:
        a = np.asarray(v, dtype=np.float64)
        return a.reshape(shape) if shape is not None else a
    except (ValueError, TypeError) as exc:
        raise _bad(data, where, f"field {key} malformed", exc) from None


def _k(data: LogData, topic: str, msg: dict[str, Any]) -> int:
    k = msg.get("k")
    if k.__class__ is not int:
        raise _bad(data, f"{topic} message", f"field k is {str(k)[:20]!r}, not an iteration number")
    return k


def resim_config(data: LogData) -> RunConfig:
    """The log's config made safe to re-run: a simulator only, and no path taken from the log.

    A log is a file anyone can hand over: its config must not pick the driver that is
    built (a real arm, its IP) nor where files are written (a fake's journal, a
    camera's device or calibration file, the log directory). Only a driver that
    declares itself a simulator (:func:`spjctl.driver.describe_driver`) is run; the
    paths are dropped (the new log goes where the command line says).
    """
    from spjctl.driver import describe_driver

    cfg = log_config(data, check_driver=True)
    model = describe_driver(cfg)
    if model is None or not model.simulated:
        raise LogError(
            f"{data.path}: driver: resim runs simulator drivers only; the log names {cfg.driver!r} "
            "(a real arm or a stand-in for one): refused"
        )
    if cfg.camera.kind not in ("analytic", "rendered"):
        raise LogError(f"{data.path}: camera.kind: resim runs simulated cameras only (the log names "
                       f"{cfg.camera.kind!r}): refused")
    return cfg.model_copy(
        update={
            "record": cfg.record.model_copy(update={"path": None, "dir": ".", "enabled": True}),
            "robot": cfg.robot.model_copy(
                update={"fake": cfg.robot.fake.model_copy(update={"journal": None})}
            ),
            "camera": cfg.camera.model_copy(update={"calibration": None, "device": "0"}),
        }
    )


def check_tolerance(tolerance: float) -> None:
    if not (math.isfinite(tolerance) and tolerance >= 0.0):
        raise ValueError(f"--tolerance must be a finite number >= 0 (got {tolerance!r})")


def replay(path: str | Path, tolerance: float = 0.0, allow_partial: bool = False) -> ReplayReport:
    """Recompute every recorded command; ``tolerance`` is on max |difference| (rad/s).

    A log that does not hold a whole run (damaged, truncated, never finalized, short) raises
    :class:`PartialLogError` unless ``allow_partial``: replaying part of a run must be asked for.
    """
    check_tolerance(tolerance)
    return replay_data(read_log(path, {T_OBS, T_CMD, T_EVENT}), tolerance, allow_partial)


def replay_data(data: LogData, tolerance: float = 0.0, allow_partial: bool = False) -> ReplayReport:
    """:func:`replay` of a log already read (its observation, command and event topics)."""
    check_tolerance(tolerance)
    problem = data.check_version()
    if problem:
        raise LogError(problem)
    partial = data.partial()
    if partial and not allow_partial:
        raise PartialLogError(f"partial log: {partial}")
    cfg = log_config(data)
    ctrl = controller_from_log(data, cfg)
    obs_msgs, cmd_msgs = data.topic(T_OBS), data.topic(T_CMD)
    with malformed(lambda: f"{data.path}: {T_CMD} messages"):
        cmds = {_k(data, T_CMD, c): c for c in cmd_msgs}
    at: dict[str, object] = {}  # the record being replayed, for the error (set before anything can fail)
    with malformed(lambda: f"{data.path}: {T_OBS} message {at['i']} (k = {clip(at['k'], 30)}) or its {T_CMD}"):
        return _replay_steps(data, obs_msgs, cmds, ctrl, tolerance, at)


def command_diff(computed: np.ndarray, recorded: np.ndarray | None) -> float:
    """max |computed - recorded| (rad/s) of one step's command. ``recorded`` None: the log left
    a non-finite command out (version 2); non-finite values match only the same non-finite
    values in the same places (0), anything else is a mismatch (inf)."""
    if recorded is None:
        return 0.0 if not np.isfinite(computed).all() else math.inf
    with np.errstate(invalid="ignore"):  # inf - inf: NaN, handled below
        d = float(np.max(np.abs(computed - recorded)))  # never empty: a controller has >= 1 joint
    if not math.isfinite(d):
        d = 0.0 if np.array_equal(computed, recorded, equal_nan=True) else math.inf
    return d


def _replay_steps(
    data: LogData, obs_msgs: list[dict], cmds: dict, ctrl: Controller, tolerance: float, at: dict[str, object]
) -> ReplayReport:
    max_diff, first, steps = 0.0, None, 0
    for i, o in enumerate(obs_msgs):
        at["i"], at["k"] = i, o.get("k") if isinstance(o, dict) else None
        if o.get("eJe") is None or not o.get("valid", False):
            continue  # a held step: the controller did not run
        c = cmds.get(_k(data, T_OBS, o))
        if c is None:
            break  # the log ends between the two messages of this step
        q = _field(data, T_OBS, o, "q")
        eJe = _field(data, T_OBS, o, "eJe", (6, q.size))
        s = _field(data, T_OBS, o, "s", (-1, 2))
        Z = _field(data, T_OBS, o, "Z")
        out = ctrl.step(s, Z, _field(data, T_OBS, o, "cMo", (4, 4), optional=True), eJe, q)
        rec = _field(data, f"{T_CMD} for {T_OBS}", c, "qdot_cmd", optional=True)
        if rec is not None and rec.shape != out.qdot.shape:
            raise _bad(data, f"{T_CMD} for {T_OBS} message k={o['k']}",
                       f"field qdot_cmd has {rec.size} values, not {out.qdot.size}")
        d = command_diff(out.qdot, rec)
        steps += 1
        max_diff = max(max_diff, d)
        if first is None and d > tolerance:
            first = int(o["k"])
    return ReplayReport(steps, max_diff, first, tolerance)


@dataclass
class ResimReport:
    steps_recorded: int
    steps_resim: int
    max_q_diff: float
    max_cmd_diff: float
    first_mismatch: int | None
    reason_recorded: str | None
    reason_resim: str
    tolerance: float

    @property
    def ok(self) -> bool:
        return (
            self.first_mismatch is None
            and self.steps_recorded == self.steps_resim
            and self.reason_recorded == self.reason_resim
        )


def resim(path: str | Path, tolerance: float = 0.0, out_path: Path | None = None) -> ResimReport:
    """Re-run the closed loop from the log's config and seed into a new log; compare q and commands."""
    return resim_data(read_log(path, {T_OBS, T_CMD, T_EVENT}), tolerance, out_path)


def resim_data(data: LogData, tolerance: float = 0.0, out_path: Path | None = None) -> ResimReport:
    """:func:`resim` of a log already read (its observation, command and event topics)."""
    import tempfile

    from spjctl.episode import run_episode

    problem = data.check_version()
    if problem:
        raise LogError(problem)
    cfg = resim_config(data)
    with tempfile.TemporaryDirectory() as tmp:
        result, p = run_episode(cfg, out_path or Path(tmp) / "resim.mcap")
        assert p is not None
        new = read_log(p, {T_OBS, T_CMD})
    first = None
    max_q = max_c = 0.0
    pairs = zip(data.topic(T_OBS), data.topic(T_CMD), new.topic(T_OBS), new.topic(T_CMD), strict=False)
    for k, (oa, ca, ob, cb) in enumerate(pairs):
        dq = float(np.max(np.abs(np.subtract(oa["q"], ob["q"]))))
        dc = float(np.max(np.abs(np.subtract(ca["qdot_applied"], cb["qdot_applied"]))))
        max_q, max_c = max(max_q, dq), max(max_c, dc)
        if first is None and max(dq, dc) > tolerance:
            first = k
    end = data.end_event()
    return ResimReport(
        len(data.topic(T_OBS)),
        len(new.topic(T_OBS)),
        max_q,
        max_c,
        first,
        end["data"]["reason"] if end else None,
        result.reason,
        tolerance,
    )
