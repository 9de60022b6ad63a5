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
  fault with 22, in emergency stop with 25, a call slower than its
  ``timeout_ms`` with 131 (METHOD_TIMEOUT); errors are ``KServerException``
  with ``get_error_code()`` / ``get_error_sub_code()``;
* it can be told to fault, to e-stop, to stall one call (delay), or to drop the
  connection (after a drop nothing reaches it, and - the pessimistic case - the
  arm keeps its last speeds);
* it keeps its own record of every call it received (``record``, optionally a
  JSON-lines ``journal`` file), so tests check what reached the arm, in the
  arm's units.

The arm is integrated kinematically on its own clock (:mod:`spjctl.rate`): a
simulated clock advanced by the loop's rate keeper (deterministic, instant
tests) or real time.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from drivers.kortex.transport import KortexApi
from spjctl.config import RunConfig
from spjctl.rate import Clock, MonotonicClock, SimClock

Array = np.ndarray

# Base_pb2.ServoingMode
UNSPECIFIED_SERVOING_MODE, SINGLE_LEVEL_SERVOING, LOW_LEVEL_SERVOING, BYPASS_SERVOING = 0, 2, 3, 4
# Errors_pb2.ErrorCodes (the ones the fake uses)
ERROR_PROTOCOL_SERVER, ERROR_DEVICE = 1, 3
# Errors_pb2.SubErrorCodes
INVALID_PARAM = 3
INVALID_SESSION = 12
INVALID_PASSWORD = 15
USER_NOT_FOUND = 16
ROBOT_IN_FAULT = 22
ROBOT_IN_EMERGENCY_STOP = 25
CONTROL_ACTUATOR_COUNT_MISMATCH = 57
CONTROL_LARGE_SPEED = 60
WRONG_SERVOING_MODE = 75
METHOD_TIMEOUT = 131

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
    def __init__(self, actuators: list[ActuatorFeedback], active_state: str) -> None:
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
Session_pb2 = SimpleNamespace(CreateSessionInfo=CreateSessionInfo)
BaseCyclic_pb2 = SimpleNamespace(Feedback=Feedback)


class RouterClientSendOptions:
    def __init__(self) -> None:
        self.andForget = False
        self.delay_ms = 0
        self.timeout_ms = 10000


# -- the arm -------------------------------------------------------------------------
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
        delay_at_s: float | None = None,
        delay_s: float = 0.0,
        journal: str | Path | None = None,
    ) -> None:
        self.clock = clock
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
        self.state = "ready"  # ready | fault | estop
        self.connected = False
        self.dropped = False
        self.sessions: list[dict[str, Any]] = []
        self.session_open = False
        self.record: list[dict[str, Any]] = []
        self._events = {"fault": fault_at_s, "estop": estop_at_s, "drop": drop_at_s}
        self._delay_at, self._delay_s = delay_at_s, float(delay_s)
        self._t = clock.now()
        self._lock = threading.RLock()
        self._journal = Path(journal) if journal else None
        if self._journal is not None:
            self._journal.parent.mkdir(parents=True, exist_ok=True)
            self._journal.write_text("")

    # -- test controls ----------------------------------------------------------------
    def fault(self) -> None:
        with self._lock:
            self._advance()
            self._apply("fault")

    def estop(self) -> None:
        with self._lock:
            self._advance()
            self._apply("estop")

    def drop(self) -> None:
        with self._lock:
            self._advance()
            self._apply("drop")

    def stall_next_call(self, seconds: float) -> None:
        with self._lock:
            self._delay_at, self._delay_s = self.clock.now(), float(seconds)

    # -- what the arm received (its own record) -------------------------------------------
    def calls(self, method: str) -> list[dict[str, Any]]:
        return [r for r in self.record if r["method"] == method]

    @property
    def stop_count(self) -> int:
        return len(self.calls("Stop"))

    @property
    def speed_commands(self) -> list[dict[str, Any]]:
        """Accepted SendJointSpeedsCommand calls (speeds in deg/s, by joint identifier)."""
        return [r for r in self.calls("SendJointSpeedsCommand") if r["ok"]]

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
        else:
            self.state = what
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

    def enter(self, method: str, options: RouterClientSendOptions | None) -> None:
        """Every call: the connection, then an injected stall (outside the lock)."""
        with self._lock:
            self._advance()
            if self.dropped or not self.connected:
                raise KClientException(f"{method}: connection to the robot lost")
            stall = 0.0
            if self._delay_at is not None and self.clock.now() >= self._delay_at:
                self._delay_at, stall = None, self._delay_s
        if stall > 0.0:
            timeout = (options.timeout_ms if options is not None else 10000) / 1000.0
            self.clock.sleep(min(stall, timeout))
            if stall > timeout:
                with self._lock:
                    self._advance()
                    raise self._error(method, ERROR_DEVICE, METHOD_TIMEOUT, f"{method} timed out")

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
            if self.state == "estop":
                raise self._error(m, ERROR_DEVICE, ROBOT_IN_EMERGENCY_STOP, "robot in emergency stop", **data)
            if self.state == "fault":
                raise self._error(m, ERROR_DEVICE, ROBOT_IN_FAULT, "robot in fault", **data)
            if self.servoing_mode != SINGLE_LEVEL_SERVOING:
                raise self._error(m, ERROR_DEVICE, WRONG_SERVOING_MODE, "not in single-level servoing", **data)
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
            self.v[:] = 0.0  # accepted in fault or e-stop too: the arm is braked anyway
            self._log("Stop", True, state=self.state)

    def clear_faults(self) -> None:
        with self._lock:
            self._need_session("ClearFaults")
            if self.state == "fault":
                self.state = "ready"
            self._log("ClearFaults", True, state=self.state)

    def feedback(self) -> Feedback:
        with self._lock:
            self._need_session("RefreshFeedback")
            pos = self._wrapped()
            vel = self.v.astype(np.float32)
            return Feedback(
                [ActuatorFeedback(float(p), float(v)) for p, v in zip(pos, vel, strict=True)],
                {"ready": "ARMSTATE_SERVOING_READY", "fault": "ARMSTATE_IN_FAULT"}.get(
                    self.state, "ARMSTATE_IN_FAULT"
                ),
            )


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
        def __init__(self, transport: TCPTransport, error_callback: Callable[[Exception], None]) -> None:
            self.transport = transport
            self.error_callback = error_callback
            self.active = True

        def SetActivationStatus(self, status: bool) -> None:
            self.active = bool(status)

        @property
        def arm(self) -> FakeKortexArm:
            if self.transport.arm is None or not self.active:
                raise KClientException("router not connected")
            return self.transport.arm

    class SessionManager:
        def __init__(self, router: RouterClient) -> None:
            self.router = router

        def CreateSession(self, info: CreateSessionInfo, options: RouterClientSendOptions | None = None) -> None:
            arm = self.router.arm
            arm.enter("CreateSession", options)
            arm.create_session(info)

        def CloseSession(self, options: RouterClientSendOptions | None = None) -> None:
            arm = self.router.arm
            arm.enter("CloseSession", options)
            arm.close_session()

    class BaseClient:
        def __init__(self, router: RouterClient) -> None:
            self.router = router

        def _arm(self, method: str, options: RouterClientSendOptions | None) -> FakeKortexArm:
            arm = self.router.arm
            arm.enter(method, options)
            return arm

        def SetServoingMode(self, info: ServoingModeInformation, deviceId: int = 0, options=None) -> None:
            self._arm("SetServoingMode", options).set_servoing_mode(info)

        def GetServoingMode(self, deviceId: int = 0, options=None) -> ServoingModeInformation:
            return ServoingModeInformation(self._arm("GetServoingMode", options).servoing_mode)

        def GetActuatorCount(self, deviceId: int = 0, options=None) -> ActuatorInformation:
            return ActuatorInformation(self._arm("GetActuatorCount", options).n)

        def SendJointSpeedsCommand(self, joint_speeds: JointSpeeds, deviceId: int = 0, options=None) -> None:
            self._arm("SendJointSpeedsCommand", options).send_joint_speeds(joint_speeds)

        def Stop(self, deviceId: int = 0, options=None) -> None:
            self._arm("Stop", options).stop()

        def ClearFaults(self, deviceId: int = 0, options=None) -> None:
            self._arm("ClearFaults", options).clear_faults()

        def GetMeasuredJointAngles(self, deviceId: int = 0, options=None) -> JointAngles:
            arm = self._arm("GetMeasuredJointAngles", options)
            return JointAngles([JointAngle(i, float(p)) for i, p in enumerate(arm.positions_deg())])

    class BaseCyclicClient:
        def __init__(self, router: RouterClient) -> None:
            self.router = router

        def RefreshFeedback(self, deviceId: int = 0, options=None) -> Feedback:
            arm = self.router.arm
            arm.enter("RefreshFeedback", options)
            return arm.feedback()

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
    )


# -- entry point ``kortex-fake`` ------------------------------------------------------
def make_fake_arm(cfg: RunConfig, clock: Clock) -> FakeKortexArm:
    from drivers.models import jaco2

    f = cfg.robot.fake
    q0 = np.asarray(cfg.robot.q0, dtype=np.float64) if cfg.robot.q0 is not None else jaco2.Q0
    return FakeKortexArm(
        clock,
        np.degrees(q0),
        np.degrees(jaco2.SPEED_LIMIT),
        actuators=f.actuators,
        username="admin",
        password="admin",
        fault_at_s=f.fault_at_s,
        estop_at_s=f.estop_at_s,
        drop_at_s=f.drop_at_s,
        delay_at_s=f.delay_at_s,
        delay_s=f.delay_s,
        journal=f.journal,
    )


def make_kortex_fake(cfg: RunConfig):  # -> adapter.KortexDriver
    """Entry point ``kortex-fake``: the Kortex adapter over this fake's ``KortexApi``.

    Simulated clock (advanced by the loop's rate keeper) unless ``loop.realtime``.
    """
    from drivers.kortex.adapter import KortexDriver, camera_kind

    clock: Clock = MonotonicClock() if cfg.loop.realtime else SimClock()
    arm = make_fake_arm(cfg, clock)
    net = FakeNetwork(clock)
    net.add(cfg.robot.fake.ip, arm)
    return KortexDriver(cfg, make_api(net), clock, camera_kind(cfg, "analytic"), fake=arm)
