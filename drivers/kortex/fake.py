"""A Kortex-compatible fake arm: the real API's names, message shapes, units and failures.

It stands in for ``kortex_api`` + a Kinova arm so that the adapter of
:mod:`drivers.kortex.adapter` runs unchanged against it (the same connection code, the
same calls) and every failure path can be exercised without hardware.

What it reproduces (SPEC section 3):

* transport and session: ``TCPTransport.connect(ip, port)``, ``RouterClient``,
  ``RouterClientSendOptions.timeout_ms``, ``SessionManager.CreateSession`` with
  ``Session_pb2.CreateSessionInfo`` (username, password,
  ``session_inactivity_timeout`` and ``connection_inactivity_timeout`` in ms);
  only the configured address answers (port 10000), any other is unreachable;
* ``BaseClient``: ``SetServoingMode`` / ``GetServoingMode``
  (``SINGLE_LEVEL_SERVOING`` = 2), ``GetActuatorCount``,
  ``SendJointSpeedsCommand`` with ``Base_pb2.JointSpeeds`` (one ``JointSpeed``
  per joint: ``joint_identifier`` 0-based, ``value`` in deg/s, ``duration`` 0),
  ``Stop``, ``GetMeasuredJointAngles``, ``ClearFaults``;
* ``BaseCyclicClient.RefreshFeedback``: ``actuators[i].position`` in degrees in
  [0, 360), ``velocity`` in deg/s; protobuf ``float`` fields are float32;
* semantics: a joint-speed command keeps the arm moving until ``Stop()`` or a
  zero command; a command missing a joint is refused with sub-code 57
  (CONTROL_ACTUATOR_COUNT_MISMATCH), a speed above a joint's limit with 60
  (CONTROL_LARGE_SPEED), any command in the wrong servoing mode with 75, in
  fault with 22, in emergency stop with 25; ``Stop()`` on an arm that is not
  moving with 19 (ROBOT_NOT_MOVING); errors are ``KServerException`` with
  ``get_error_code()`` / ``get_error_sub_code()``;
* client side, as ``kortex_api`` does it: a call that gets no answer within its
  ``timeout_ms`` raises ``concurrent.futures.TimeoutError`` (the stub's
  ``future.result(timeout)``), not a server error; a connection reset raises the
  socket's ``ConnectionResetError`` from ``send``; a deactivated router
  (``SetActivationStatus(False)``) ``KClientException``; ``SessionManager(router,
  connectionTimeoutCallback)`` calls its callback when nothing came back for
  ``session_inactivity_timeout`` ms (the real one's keep-alive thread; here
  checked on the arm's clock at every call and while a call waits);
  ``CloseSession`` never raises (the real one swallows its errors);
* vision module: ``DeviceManagerClient.ReadAllDevices`` lists it (``DeviceConfig_pb2.VISION``),
  ``VisionConfigClient.GetIntrinsicParameters`` gives its colour intrinsics (the model's
  640x480 values, no distortion), float32 as protobuf has them;
* arm state: ``Common_pb2.ArmState`` values (``ARMSTATE_SERVOING_READY`` = 7,
  ``ARMSTATE_IN_FAULT`` = 4, ...) in ``RefreshFeedback().base.active_state``;
* it can be told to fault, to e-stop, to stall one call (delay), to drop the
  connection (reset: nothing reaches it any more) or to fall silent (no answer
  to anything: calls time out, the session callback fires); in both of the
  last two - the pessimistic case - the arm keeps its last speeds;
* it keeps its own record of every call it received (``record``, optionally a
  JSON-lines ``journal`` file), so tests check what reached the arm, in the
  arm's units. Journal lines: ``{"t", "method", "ok", ...}``; a refused call
  has ``"error": <sub-code>``, a call that got no answer ``"timed_out": true``.

:func:`make_kortex_fake` builds it from a kinematic model (actuator count, limits,
speeds and start pose: a Gen3 unless ``robot.model`` says otherwise).

The arm is integrated kinematically on its own clock (:mod:`spjctl.rate`): a
simulated clock advanced by the loop's rate keeper (deterministic, instant
tests) or real time.
"""

from __future__ import annotations

import contextlib
import json
import math
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import TimeoutError as FutureTimeout
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from drivers.kortex.transport import SUB_ERROR_NAMES, KortexApi
from spjctl.config import RunConfig
from spjctl.driver import DriverModel, described_by
from spjctl.rate import Clock, MonotonicClock, SimClock

Array = np.ndarray

# Base_pb2.ServoingMode
UNSPECIFIED_SERVOING_MODE, SINGLE_LEVEL_SERVOING, LOW_LEVEL_SERVOING, BYPASS_SERVOING = 0, 2, 3, 4


class _Enum:
    """A protobuf enum's Python surface (``EnumTypeWrapper``): Name, Value, items, attributes."""

    def __init__(self, name: str, values: dict[str, int]) -> None:
        self._name, self._values = name, dict(values)
        self._names = {v: k for k, v in values.items()}
        for k, v in values.items():
            setattr(self, k, v)

    def Name(self, number: int) -> str:
        try:
            return self._names[int(number)]
        except KeyError:
            raise ValueError(f"Enum {self._name} has no name defined for value {number!r}") from None

    def Value(self, name: str) -> int:
        try:
            return self._values[name]
        except KeyError:
            raise ValueError(f"Enum {self._name} has no value defined for name {name!r}") from None

    def items(self) -> list[tuple[str, int]]:
        return list(self._values.items())


# Errors_pb2.ErrorCodes
ErrorCodes = _Enum(
    "ErrorCodes",
    {"ERROR_NONE": 0, "ERROR_PROTOCOL_SERVER": 1, "ERROR_PROTOCOL_CLIENT": 2, "ERROR_DEVICE": 3, "ERROR_INTERNAL": 4},
)
ERROR_PROTOCOL_SERVER, ERROR_PROTOCOL_CLIENT, ERROR_DEVICE = 1, 2, 3
# Errors_pb2.SubErrorCodes (the values of Kinova's API reference; the fake uses a few)
SubErrorCodes = _Enum("SubErrorCodes", {v: k for k, v in SUB_ERROR_NAMES.items()})
INVALID_PARAM = 3
INVALID_SESSION = 12
INVALID_PASSWORD = 15
USER_NOT_FOUND = 16
ROBOT_NOT_MOVING = 19
ROBOT_IN_FAULT = 22
ROBOT_IN_EMERGENCY_STOP = 25
CONTROL_ACTUATOR_COUNT_MISMATCH = 57
CONTROL_LARGE_SPEED = 60
WRONG_SERVOING_MODE = 75
SESSION_NOT_IN_CONTROL = 130
METHOD_TIMEOUT = 131

# Common_pb2.ArmState
ArmState = _Enum(
    "ArmState",
    {
        "ARMSTATE_UNSPECIFIED": 0,
        "ARMSTATE_BASE_INITIALIZATION": 1,
        "ARMSTATE_IDLE": 2,
        "ARMSTATE_INITIALIZATION": 3,
        "ARMSTATE_IN_FAULT": 4,
        "ARMSTATE_MAINTENANCE": 5,
        "ARMSTATE_SERVOING_LOW_LEVEL": 6,
        "ARMSTATE_SERVOING_READY": 7,
        "ARMSTATE_SERVOING_PLAYING_SEQUENCE": 8,
        "ARMSTATE_SERVOING_MANUALLY_CONTROLLED": 9,
        "ARMSTATE_RESERVED": 255,
    },
)
ARMSTATE_IN_FAULT, ARMSTATE_SERVOING_READY = 4, 7

TCP_PORT = 10000


# -- exceptions (kortex_api.Exceptions) ---------------------------------------------
class KException(Exception):  # noqa: N818 - the real API's name
    pass


class KClientException(KException):
    """Client-side failure (no connection, transport closed)."""


class KServerException(KException):
    """The robot refused a call: ``get_error_code()`` / ``get_error_sub_code()``."""

    def __init__(self, code: int, sub_code: int, description: str) -> None:
        super().__init__(f"Server error name={code}, sub name={sub_code} => {description}")
        self._code = code
        self._sub = sub_code

    def get_error_code(self) -> int:
        return self._code

    def get_error_sub_code(self) -> int:
        return self._sub


# -- messages (kortex_api.autogen.messages) ---------------------------------------------
def _f32(x: float) -> float:
    """A protobuf ``float`` field stores float32."""
    return float(np.float32(x))


class _Repeated(list):
    def __init__(self, factory: Callable[[], Any]) -> None:
        super().__init__()
        self._factory = factory

    def add(self) -> Any:
        item = self._factory()
        self.append(item)
        return item


class JointSpeed:
    def __init__(self) -> None:
        self._id = 0
        self._value = 0.0
        self._duration = 0

    @property
    def joint_identifier(self) -> int:
        return self._id

    @joint_identifier.setter
    def joint_identifier(self, v: int) -> None:
        if int(v) != v or v < 0:
            raise ValueError(f"joint_identifier is a uint32, got {v!r}")
        self._id = int(v)

    @property
    def value(self) -> float:
        return self._value

    @value.setter
    def value(self, v: float) -> None:
        self._value = _f32(v)

    @property
    def duration(self) -> int:
        return self._duration

    @duration.setter
    def duration(self, v: int) -> None:
        if int(v) != v or v < 0:
            raise ValueError(f"duration is a uint32, got {v!r}")
        self._duration = int(v)


class JointSpeeds:
    def __init__(self) -> None:
        self.joint_speeds: _Repeated = _Repeated(JointSpeed)


class ServoingModeInformation:
    def __init__(self, servoing_mode: int = UNSPECIFIED_SERVOING_MODE) -> None:
        self.servoing_mode = servoing_mode


class ActuatorInformation:
    def __init__(self, count: int) -> None:
        self.count = count


class JointAngle:
    def __init__(self, joint_identifier: int, value: float) -> None:
        self.joint_identifier = joint_identifier
        self.value = value


class JointAngles:
    def __init__(self, angles: list[JointAngle]) -> None:
        self.joint_angles = angles


class ActuatorFeedback:
    def __init__(self, position: float, velocity: float) -> None:
        self.position = position
        self.velocity = velocity


class Feedback:
    def __init__(self, actuators: list[ActuatorFeedback], active_state: int) -> None:
        self.actuators = actuators
        self.base = SimpleNamespace(active_state=active_state)


class CreateSessionInfo:
    def __init__(self) -> None:
        self.username = ""
        self.password = ""
        self.session_inactivity_timeout = 0  # ms
        self.connection_inactivity_timeout = 0  # ms


Base_pb2 = SimpleNamespace(
    JointSpeeds=JointSpeeds,
    JointSpeed=JointSpeed,
    ServoingModeInformation=ServoingModeInformation,
    UNSPECIFIED_SERVOING_MODE=UNSPECIFIED_SERVOING_MODE,
    SINGLE_LEVEL_SERVOING=SINGLE_LEVEL_SERVOING,
    LOW_LEVEL_SERVOING=LOW_LEVEL_SERVOING,
    BYPASS_SERVOING=BYPASS_SERVOING,
)
class SensorIdentifier:
    def __init__(self) -> None:
        self.sensor = 0


class DistortionCoefficients:
    def __init__(self, k1: float = 0.0, k2: float = 0.0, p1: float = 0.0, p2: float = 0.0, k3: float = 0.0) -> None:
        self.k1, self.k2, self.p1, self.p2, self.k3 = (_f32(v) for v in (k1, k2, p1, p2, k3))


class IntrinsicParameters:
    def __init__(self, sensor: int, resolution: int, fx: float, fy: float, cx: float, cy: float,
                 dist: DistortionCoefficients) -> None:
        self.sensor, self.resolution = sensor, resolution
        self.focal_length_x, self.focal_length_y = _f32(fx), _f32(fy)
        self.principal_point_x, self.principal_point_y = _f32(cx), _f32(cy)
        self.distortion_coeffs = dist


class DeviceHandle:
    def __init__(self, device_type: int, device_identifier: int) -> None:
        self.device_type, self.device_identifier = device_type, device_identifier


class DeviceHandles:
    def __init__(self, handles: list[DeviceHandle]) -> None:
        self.device_handle = handles


# VisionConfig_pb2.Sensor / Resolution, DeviceConfig_pb2.DeviceType (the values the fake uses)
Resolution = _Enum(
    "Resolution",
    {
        "RESOLUTION_UNSPECIFIED": 0, "RESOLUTION_320x240": 1, "RESOLUTION_424x240": 2, "RESOLUTION_480x270": 3,
        "RESOLUTION_640x480": 4, "RESOLUTION_1280x720": 5, "RESOLUTION_1920x1080": 6,
    },
)
VisionConfig_pb2 = SimpleNamespace(
    SensorIdentifier=SensorIdentifier, IntrinsicParameters=IntrinsicParameters, Resolution=Resolution,
    SENSOR_UNSPECIFIED=0, SENSOR_COLOR=1, SENSOR_DEPTH=2, **dict(Resolution.items()),
)
DEVICE_BASE, DEVICE_VISION = 1, 10  # arbitrary distinct ids: the adapter compares with DeviceConfig_pb2.VISION
DeviceConfig_pb2 = SimpleNamespace(BASE=DEVICE_BASE, VISION=DEVICE_VISION)

Session_pb2 = SimpleNamespace(CreateSessionInfo=CreateSessionInfo)
BaseCyclic_pb2 = SimpleNamespace(Feedback=Feedback)
Errors_pb2 = SimpleNamespace(ErrorCodes=ErrorCodes, SubErrorCodes=SubErrorCodes, **dict(SubErrorCodes.items()))
Common_pb2 = SimpleNamespace(ArmState=ArmState, **dict(ArmState.items()))


class RouterClientSendOptions:
    def __init__(self) -> None:
        self.andForget = False
        self.delay_ms = 0
        self.timeout_ms = 10000

    def getTimeoutInSecond(self) -> float:
        return self.timeout_ms / 1000


def _timeout_s(options: RouterClientSendOptions | None) -> float:
    # The stubs' default argument is a fresh RouterClientSendOptions(): 10 s.
    return (options if options is not None else RouterClientSendOptions()).getTimeoutInSecond()


# -- the arm -------------------------------------------------------------------------
class SessionWatch:
    """What the real SessionManager's keep-alive thread tracks: the last answer from the arm."""

    def __init__(self, callback: Callable[[], None], inactivity_s: float, now: float) -> None:
        self.callback = callback
        self.inactivity_s = inactivity_s
        self.last_rx = now  # reset at every answer, and after each firing (as the real thread does)
        self.fired = 0

    @property
    def due(self) -> float:
        return self.last_rx + self.inactivity_s


class FakeKortexArm:
    """The robot behind the fake API: state, kinematic integration, faults, record."""

    def __init__(
        self,
        clock: Clock,
        q0_deg: Array,
        speed_limit_deg: Array,
        *,
        actuators: int | None = None,
        username: str = "admin",
        password: str = "admin",
        servoing_mode: int = SINGLE_LEVEL_SERVOING,
        fault_at_s: float | None = None,
        estop_at_s: float | None = None,
        drop_at_s: float | None = None,
        silence_at_s: float | None = None,
        delay_at_s: float | None = None,
        delay_s: float = 0.0,
        journal: str | Path | None = None,
        vision: IntrinsicParameters | None = None,
    ) -> None:
        self.clock = clock
        #: The vision module's colour intrinsics (VisionConfig); None = an arm without one.
        self.vision = vision
        self.n = int(actuators) if actuators is not None else len(q0_deg)
        q0 = np.zeros(self.n)
        m = min(self.n, len(q0_deg))
        q0[:m] = np.asarray(q0_deg, dtype=np.float64)[:m]
        lim = np.full(self.n, float(np.min(speed_limit_deg)))
        lim[:m] = np.asarray(speed_limit_deg, dtype=np.float64)[:m]
        self.q = q0  # deg, integrated without wrapping
        self.v = np.zeros(self.n)  # deg/s, the command in effect
        self.speed_limit_deg = lim
        self.username, self.password = username, password
        self.servoing_mode = servoing_mode
        self.state = ARMSTATE_SERVOING_READY  # Common_pb2.ArmState
        self.estopped = False  # an e-stop is a fault state whose commands get sub-code 25
        self.connected = False
        self.dropped = False  # connection reset: every send fails at once
        self.silent = False  # nothing answers: every call times out
        self.controlled_elsewhere = False  # another session holds control (single-level servoing)
        self.sessions: list[dict[str, Any]] = []
        self.session_open = False
        self.watches: list[SessionWatch] = []
        self.record: list[dict[str, Any]] = []
        self._events = {"fault": fault_at_s, "estop": estop_at_s, "drop": drop_at_s, "silence": silence_at_s}
        self._delay_at, self._delay_s = delay_at_s, float(delay_s)
        self._t = clock.now()
        self._lock = threading.RLock()
        self._journal = Path(journal) if journal else None
        if self._journal is not None:
            self._journal.parent.mkdir(parents=True, exist_ok=True)
            try:  # exclusive create: a journal path naming an existing file (a log, ...) never truncates it
                with open(self._journal, "x"):
                    pass
            except FileExistsError:
                raise FileExistsError(
                    f"robot.fake.journal: {self._journal} exists (the fake never overwrites a file: "
                    "remove it or name a new one)"
                ) from None

    # -- test controls ----------------------------------------------------------------
    def fault(self) -> None:
        self._inject("fault")

    def estop(self) -> None:
        self._inject("estop")

    def drop(self) -> None:
        self._inject("drop")

    def silence(self) -> None:
        self._inject("silence")

    def _inject(self, what: str) -> None:
        with self._lock:
            self._advance()
            self._apply(what)

    def seize_control_at(self, t: float) -> None:
        """From ``t`` on another client (the Web App, another program) holds control: commands get 130."""
        with self._lock:
            self._events["seize"] = t

    def stall_next_call(self, seconds: float) -> None:
        with self._lock:
            self._delay_at, self._delay_s = self.clock.now(), float(seconds)

    # -- what the arm received (its own record) -------------------------------------------
    def calls(self, method: str) -> list[dict[str, Any]]:
        return [r for r in self.record if r["method"] == method]

    @property
    def stop_count(self) -> int:
        """Stop() calls that reached the arm (answered or refused, e.g. 19 on a still arm)."""
        return len(self.calls("Stop"))

    @property
    def speed_commands(self) -> list[dict[str, Any]]:
        """Accepted SendJointSpeedsCommand calls (speeds in deg/s, by joint identifier)."""
        return [r for r in self.calls("SendJointSpeedsCommand") if r["ok"]]

    @property
    def state_name(self) -> str:
        return ArmState.Name(self.state)

    def positions_deg(self) -> Array:
        """Joint positions as the feedback reports them: float32 degrees in [0, 360)."""
        with self._lock:
            self._advance()
            return self._wrapped()

    # -- physics ----------------------------------------------------------------------
    def _wrapped(self) -> Array:
        p = np.mod(self.q, 360.0).astype(np.float32)
        p[p >= np.float32(360.0)] = np.float32(0.0)  # float32 rounding of 359.99999...
        return p

    def _apply(self, what: str) -> None:
        self._events[what] = None
        if what == "drop":
            self.dropped = True  # the arm keeps its speeds: nothing can reach it any more
        elif what == "silence":
            self.silent = True  # ditto, but calls hang until their timeout instead of failing
        elif what == "seize":
            self.controlled_elsewhere = True
        else:
            self.state = ARMSTATE_IN_FAULT
            self.estopped = self.estopped or what == "estop"
            self.v[:] = 0.0  # a fault or an e-stop brakes the arm

    def _advance(self) -> None:
        """Integrate q up to now, firing scheduled faults on the way."""
        now = self.clock.now()
        while True:
            due = [(t, k) for k, t in self._events.items() if t is not None and t <= now]
            if not due:
                break
            te, what = min(due)
            te = max(te, self._t)
            self.q += self.v * (te - self._t)
            self._t = te
            self._apply(what)
        self.q += self.v * (now - self._t)
        self._t = now

    def _log(self, method: str, ok: bool, **data: Any) -> None:
        rec = {"t": self._t, "method": method, "ok": ok, **data}
        self.record.append(rec)
        if self._journal is not None:
            with open(self._journal, "a") as f:
                f.write(json.dumps(rec) + "\n")
                f.flush()

    def _error(self, method: str, code: int, sub: int, text: str, **data: Any) -> KServerException:
        self._log(method, False, error=sub, **data)
        return KServerException(code, sub, text)

    # -- the client's side of the wire ------------------------------------------------
    def watch(self, callback: Callable[[], None], inactivity_ms: int) -> SessionWatch:
        with self._lock:
            w = SessionWatch(callback, inactivity_ms / 1000.0, self.clock.now())
            self.watches.append(w)
            return w

    def unwatch(self, w: SessionWatch) -> None:
        with self._lock:
            if w in self.watches:
                self.watches.remove(w)

    def _fire_watches(self) -> None:
        """The keep-alive thread's check, at the current time: fire every overdue callback."""
        now = self.clock.now()
        for w in list(self.watches):
            while w.inactivity_s > 0 and now > w.due:
                w.last_rx = w.due  # the real thread resets its stamp so it fires once per period
                w.fired += 1
                w.callback()

    def _wait(self, seconds: float) -> None:
        """Wait on the clock for an answer that may not come; the session thread runs meanwhile."""
        end = self.clock.now() + seconds
        while True:
            now = self.clock.now()
            nxt = min([w.due for w in self.watches if w.inactivity_s > 0 and w.due > now] + [end])
            if nxt > now:
                self.clock.sleep(nxt - now + (1e-9 if nxt < end else 0.0))
            self._fire_watches()
            if self.clock.now() >= end:
                return

    def answered(self) -> None:
        """An answer (a result or a server error) reached the client: the session is alive."""
        now = self.clock.now()
        for w in self.watches:
            w.last_rx = now

    def enter(self, method: str, options: RouterClientSendOptions | None) -> None:
        """Every call: the connection, the session thread, then an injected stall (outside the lock)."""
        with self._lock:
            self._advance()
            self._fire_watches()
            if self.dropped:
                raise ConnectionResetError(104, f"Connection reset by peer ({method})")
            if not self.connected:
                raise KClientException(f"{method}: not connected")
            silent = self.silent
            stall = 0.0
            if not silent and self._delay_at is not None and self.clock.now() >= self._delay_at:
                self._delay_at, stall = None, self._delay_s
        timeout = _timeout_s(options)
        if silent:  # nothing reaches the arm and nothing comes back
            self._wait(timeout)
            raise FutureTimeout()
        if stall > 0.0:
            self._wait(min(stall, timeout))
            if stall > timeout:  # the arm drops the late request; the client's future times out
                with self._lock:
                    self._advance()
                    self._log(method, False, timed_out=True, timeout_ms=round(timeout * 1000.0))
                raise FutureTimeout()

    # -- API ---------------------------------------------------------------------------
    def create_session(self, info: CreateSessionInfo) -> None:
        with self._lock:
            self._advance()
            data = {
                "username": info.username,
                "session_inactivity_timeout": info.session_inactivity_timeout,
                "connection_inactivity_timeout": info.connection_inactivity_timeout,
            }
            if info.username != self.username:
                raise self._error("CreateSession", ERROR_PROTOCOL_SERVER, USER_NOT_FOUND, "unknown user", **data)
            if info.password != self.password:
                raise self._error("CreateSession", ERROR_PROTOCOL_SERVER, INVALID_PASSWORD, "bad password", **data)
            for k in ("session_inactivity_timeout", "connection_inactivity_timeout"):
                v = data[k]
                if not isinstance(v, int) or v <= 0:
                    raise self._error("CreateSession", ERROR_DEVICE, INVALID_PARAM, f"{k} must be > 0 ms", **data)
            self.sessions.append(data)
            self.session_open = True
            self._log("CreateSession", True, **data)

    def _need_session(self, method: str) -> None:
        if not self.session_open:
            raise self._error(method, ERROR_PROTOCOL_SERVER, INVALID_SESSION, "no session")

    def close_session(self) -> None:
        with self._lock:
            self._need_session("CloseSession")
            self.session_open = False
            self._log("CloseSession", True)

    def set_servoing_mode(self, info: ServoingModeInformation) -> None:
        with self._lock:
            self._need_session("SetServoingMode")
            mode = int(info.servoing_mode)
            if mode not in (SINGLE_LEVEL_SERVOING, LOW_LEVEL_SERVOING, BYPASS_SERVOING):
                raise self._error("SetServoingMode", ERROR_DEVICE, INVALID_PARAM, f"mode {mode}", mode=mode)
            self.servoing_mode = mode
            self._log("SetServoingMode", True, mode=mode)

    def send_joint_speeds(self, msg: JointSpeeds) -> None:
        m = "SendJointSpeedsCommand"
        with self._lock:
            self._need_session(m)
            entries = list(msg.joint_speeds)
            speeds = {int(e.joint_identifier): float(e.value) for e in entries}
            data = {"speeds_deg": [[int(e.joint_identifier), float(e.value)] for e in entries]}
            if self.estopped:
                raise self._error(m, ERROR_DEVICE, ROBOT_IN_EMERGENCY_STOP, "robot in emergency stop", **data)
            if self.state == ARMSTATE_IN_FAULT:
                raise self._error(m, ERROR_DEVICE, ROBOT_IN_FAULT, "robot in fault", **data)
            if self.servoing_mode != SINGLE_LEVEL_SERVOING:
                raise self._error(m, ERROR_DEVICE, WRONG_SERVOING_MODE, "not in single-level servoing", **data)
            if self.controlled_elsewhere:
                raise self._error(m, ERROR_DEVICE, SESSION_NOT_IN_CONTROL, "session not in control", **data)
            if len(entries) != self.n or sorted(speeds) != list(range(self.n)):
                raise self._error(
                    m, ERROR_DEVICE, CONTROL_ACTUATOR_COUNT_MISMATCH,
                    f"{len(entries)} joint speeds for {self.n} actuators", **data,
                )
            for e in entries:
                if e.duration != 0 or not math.isfinite(e.value):
                    raise self._error(m, ERROR_DEVICE, INVALID_PARAM, "bad joint speed", **data)
                if abs(e.value) > self.speed_limit_deg[e.joint_identifier]:
                    raise self._error(
                        m, ERROR_DEVICE, CONTROL_LARGE_SPEED,
                        f"joint {e.joint_identifier}: {e.value} deg/s above "
                        f"{self.speed_limit_deg[e.joint_identifier]} deg/s", **data,
                    )
            for j, v in speeds.items():
                self.v[j] = v
            self._log(m, True, **data)

    def stop(self) -> None:
        with self._lock:
            self._need_session("Stop")
            if not np.any(self.v):  # braked by a fault, an earlier Stop or a zero command
                raise self._error(
                    "Stop", ERROR_DEVICE, ROBOT_NOT_MOVING, "robot is not moving", state=self.state_name
                )
            self.v[:] = 0.0
            self._log("Stop", True, state=self.state_name)

    def clear_faults(self) -> None:
        with self._lock:
            self._need_session("ClearFaults")
            if self.state == ARMSTATE_IN_FAULT and not self.estopped:  # an e-stop must be released first
                self.state = ARMSTATE_SERVOING_READY
            self._log("ClearFaults", True, state=self.state_name)

    def devices(self) -> DeviceHandles:
        with self._lock:
            self._need_session("ReadAllDevices")
            hs = [DeviceHandle(DEVICE_BASE, 1)] + ([DeviceHandle(DEVICE_VISION, 2)] if self.vision else [])
            self._log("ReadAllDevices", True)
            return DeviceHandles(hs)

    def intrinsics(self, sensor: SensorIdentifier, device_id: int) -> IntrinsicParameters:
        m = "GetIntrinsicParameters"
        with self._lock:
            self._need_session(m)
            if self.vision is None or device_id != 2 or sensor.sensor != VisionConfig_pb2.SENSOR_COLOR:
                raise self._error(m, ERROR_DEVICE, INVALID_PARAM, "no such sensor", device=device_id)
            self._log(m, True, device=device_id, sensor=sensor.sensor)
            return self.vision

    def feedback(self) -> Feedback:
        with self._lock:
            self._need_session("RefreshFeedback")
            pos = self._wrapped()
            vel = self.v.astype(np.float32)
            return Feedback([ActuatorFeedback(float(p), float(v)) for p, v in zip(pos, vel, strict=True)], self.state)


class FakeNetwork:
    """Which (ip, port) answers; unreachable addresses time out on the clock."""

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self.hosts: dict[tuple[str, int], FakeKortexArm] = {}

    def add(self, ip: str, arm: FakeKortexArm, port: int = TCP_PORT) -> None:
        self.hosts[(ip, port)] = arm

    def probe(self, ip: str, port: int, timeout_s: float) -> None:
        if (ip, port) not in self.hosts:
            self.clock.sleep(timeout_s)  # no answer: the connect attempt times out
            raise TimeoutError(f"no answer from {ip}:{port} after {timeout_s * 1e3:.0f} ms")

    def arm_at(self, ip: str, port: int) -> FakeKortexArm:
        if (ip, port) not in self.hosts:
            raise KClientException(f"cannot connect to {ip}:{port}")
        return self.hosts[(ip, port)]


def drop_connection_timeout_callback() -> None:
    """kortex_api's default connection-timeout callback: one line on stderr."""
    print(f"[SessionManager] Connection timeout detected ({time.time()})", file=sys.stderr)


def make_api(network: FakeNetwork) -> KortexApi:
    """The fake's ``kortex_api`` surface, bound to ``network``."""

    class TCPTransport:
        def __init__(self) -> None:
            self.arm: FakeKortexArm | None = None

        def connect(self, ip: str, port: int) -> None:
            self.arm = network.arm_at(ip, port)
            self.arm.connected = True

        def disconnect(self) -> None:
            if self.arm is not None:
                self.arm.connected = False

    class RouterClient:
        def __init__(self, transport: TCPTransport, errorCallback: Callable[[Exception], None] | None = None) -> None:
            self.transport = transport
            self.errorCallback = errorCallback
            self.m_isActive = True

        def SetActivationStatus(self, isActive: bool) -> None:
            self.m_isActive = bool(isActive)

        def rpc(self, method: str, options: RouterClientSendOptions | None, fn: Callable[[FakeKortexArm], Any]) -> Any:
            """One call: sent, answered (a result or a server error) or timed out, as the stubs do."""
            if not self.m_isActive:
                raise KClientException("Activation Status set to False")
            arm = self.transport.arm
            if arm is None:
                raise KClientException(f"{method}: transport not connected")
            arm.enter(method, options)
            try:
                return fn(arm)
            finally:  # a KServerException is an answer too
                arm.answered()

    class SessionManager:
        def __init__(
            self, router: RouterClient, connectionTimeoutCallback: Callable[[], None] = drop_connection_timeout_callback
        ) -> None:
            self.router = router
            self.m_connectionTimeoutCallback = connectionTimeoutCallback
            self._watch: SessionWatch | None = None

        def CreateSession(self, createSessionInfo: CreateSessionInfo, options=None) -> None:
            self.router.rpc("CreateSession", options, lambda arm: arm.create_session(createSessionInfo))
            arm = self.router.transport.arm
            assert arm is not None
            # The real one starts its keep-alive thread here, watching session_inactivity_timeout.
            self._watch = arm.watch(self.m_connectionTimeoutCallback, createSessionInfo.session_inactivity_timeout)

        def CloseSession(self, options=None) -> None:
            """Never raises (the real one passes on a timeout and prints any other error)."""
            if self._watch is not None and self.router.transport.arm is not None:
                self.router.transport.arm.unwatch(self._watch)
            self._watch = None
            with contextlib.suppress(Exception):
                self.router.rpc("CloseSession", options, lambda arm: arm.close_session())

    class BaseClient:
        def __init__(self, router: RouterClient) -> None:
            self.router = router

        def SetServoingMode(self, servoingmodeinformation, deviceId: int = 0, options=None) -> None:
            self.router.rpc("SetServoingMode", options, lambda a: a.set_servoing_mode(servoingmodeinformation))

        def GetServoingMode(self, deviceId: int = 0, options=None) -> ServoingModeInformation:
            return self.router.rpc("GetServoingMode", options, lambda a: ServoingModeInformation(a.servoing_mode))

        def GetActuatorCount(self, deviceId: int = 0, options=None) -> ActuatorInformation:
            return self.router.rpc("GetActuatorCount", options, lambda a: ActuatorInformation(a.n))

        def SendJointSpeedsCommand(self, jointspeeds: JointSpeeds, deviceId: int = 0, options=None) -> None:
            self.router.rpc("SendJointSpeedsCommand", options, lambda a: a.send_joint_speeds(jointspeeds))

        def Stop(self, deviceId: int = 0, options=None) -> None:
            self.router.rpc("Stop", options, lambda a: a.stop())

        def ClearFaults(self, deviceId: int = 0, options=None) -> None:
            self.router.rpc("ClearFaults", options, lambda a: a.clear_faults())

        def GetMeasuredJointAngles(self, deviceId: int = 0, options=None) -> JointAngles:
            return self.router.rpc(
                "GetMeasuredJointAngles",
                options,
                lambda a: JointAngles([JointAngle(i, float(p)) for i, p in enumerate(a.positions_deg())]),
            )

    class BaseCyclicClient:
        def __init__(self, router: RouterClient) -> None:
            self.router = router

        def RefreshFeedback(self, deviceId: int = 0, options=None) -> Feedback:
            return self.router.rpc("RefreshFeedback", options, lambda a: a.feedback())

    class DeviceManagerClient:
        def __init__(self, router: RouterClient) -> None:
            self.router = router

        def ReadAllDevices(self, deviceId: int = 0, options=None) -> DeviceHandles:
            return self.router.rpc("ReadAllDevices", options, lambda a: a.devices())

    class VisionConfigClient:
        def __init__(self, router: RouterClient) -> None:
            self.router = router

        def GetIntrinsicParameters(self, sensorid: SensorIdentifier, deviceId: int = 0, options=None):
            return self.router.rpc("GetIntrinsicParameters", options, lambda a: a.intrinsics(sensorid, deviceId))

    return KortexApi(
        name="kortex-fake",
        TCPTransport=TCPTransport,
        RouterClient=RouterClient,
        RouterClientSendOptions=RouterClientSendOptions,
        SessionManager=SessionManager,
        BaseClient=BaseClient,
        BaseCyclicClient=BaseCyclicClient,
        Base_pb2=Base_pb2,
        Session_pb2=Session_pb2,
        KServerException=KServerException,
        probe=network.probe,
        Errors_pb2=Errors_pb2,
        Common_pb2=Common_pb2,
        DeviceManagerClient=DeviceManagerClient,
        VisionConfigClient=VisionConfigClient,
        DeviceConfig_pb2=DeviceConfig_pb2,
        VisionConfig_pb2=VisionConfig_pb2,
    )


# -- entry point ``kortex-fake`` ------------------------------------------------------
def make_fake_arm(cfg: RunConfig, clock: Clock, model: Any) -> FakeKortexArm:
    """The arm of ``model`` (a RobotModel): its actuator count, speed limits (deg/s) and start pose."""
    f = cfg.robot.fake
    q0 = np.asarray(cfg.robot.q0, dtype=np.float64) if cfg.robot.q0 is not None else np.asarray(model.q0)
    return FakeKortexArm(
        clock,
        np.degrees(q0),
        np.degrees(np.asarray(model.qdot_max, dtype=np.float64)),
        actuators=f.actuators,
        username="admin",
        password="admin",
        fault_at_s=f.fault_at_s,
        estop_at_s=f.estop_at_s,
        drop_at_s=f.drop_at_s,
        silence_at_s=f.silence_at_s,
        delay_at_s=f.delay_at_s,
        delay_s=f.delay_s,
        journal=f.journal,
        vision=IntrinsicParameters(
            VisionConfig_pb2.SENSOR_COLOR, Resolution.RESOLUTION_640x480, *model.intrinsics_640,
            DistortionCoefficients(),
        ),
    )


def describe_kortex_fake(cfg: RunConfig) -> DriverModel:
    """The adapter's model; the fake stands in for a real arm: not simulated."""
    from drivers.kortex.adapter import describe_kortex

    return describe_kortex(cfg)


@described_by(describe_kortex_fake)
def make_kortex_fake(cfg: RunConfig):  # -> adapter.KortexDriver
    """Entry point ``kortex-fake``: the Kortex adapter over this fake's ``KortexApi``.

    Simulated clock (advanced by the loop's rate keeper) unless ``loop.realtime``.
    """
    from drivers.kortex.adapter import KortexDriver, camera_kind, kortex_model

    model = kortex_model(cfg)
    clock: Clock = MonotonicClock() if cfg.loop.realtime else SimClock()
    arm = make_fake_arm(cfg, clock, model)
    net = FakeNetwork(clock)
    net.add(cfg.robot.fake.ip, arm)
    return KortexDriver(cfg, make_api(net), clock, camera_kind(cfg, "analytic"), model, fake=arm)
