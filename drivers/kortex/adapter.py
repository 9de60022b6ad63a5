"""Kinova Kortex velocity adapter (drivers ``kortex`` and ``kortex-fake``).

The adapter speaks the Kortex API as it is (SPEC section 3) through a small
seam, :class:`KortexApi`: the handful of ``kortex_api`` names it uses
(``TCPTransport``, ``RouterClient``, ``RouterClientSendOptions``,
``SessionManager``, ``BaseClient``, ``BaseCyclicClient``, ``Base_pb2``,
``Session_pb2``, ``KServerException``) plus a reachability probe. The real
package fills it (:func:`load_kortex_api`, imported lazily: it is not on PyPI)
and so does the fake (:func:`drivers.kortex.fake.make_api`); everything below
runs the same on both.

* Session: ``CreateSessionInfo`` with ``robot.session_timeout_ms`` and
  ``robot.connection_timeout_ms`` (ms), TCP ``robot.port`` (10000). The
  address is probed first, so an unreachable arm fails within
  ``robot.connection_timeout_ms`` with one clear line.
* Servoing: ``SINGLE_LEVEL_SERVOING`` is set at connect.
* Command: ``SendJointSpeedsCommand`` with every joint (``joint_identifier``
  0-based, ``value`` in deg/s, ``duration`` 0). Values are clipped to the
  driver's per-joint limit and rounded toward zero to float32 (protobuf
  ``float``), so no value on the wire exceeds the configured limit.
* Feedback: ``RefreshFeedback().actuators[i].position`` (degrees in [0, 360))
  unwrapped continuously into radians: the first reading takes the 2 pi
  branch inside the joint's limits nearest the model's start pose, later ones
  add the wrapped difference (valid below 180 deg per period).
* Model: the Jaco-2 7-DoF of :mod:`drivers.models.jaco2` (its q is taken to be the
  actuator angle the arm reports, as in Kinova's DH table);
  ``GetActuatorCount()`` must equal its joint count.
* Failures: ``KServerException`` sub-codes become named stops
  (:class:`KortexFailure`, a :class:`spjctl.safety.SafetyStop`): 22
  ROBOT_IN_FAULT -> ``robot_fault``, 25 ROBOT_IN_EMERGENCY_STOP ->
  ``emergency_stop``, 60 CONTROL_LARGE_SPEED -> ``speed_rejected``, 75
  WRONG_SERVOING_MODE -> ``wrong_servoing_mode``, 131 METHOD_TIMEOUT ->
  ``timeout``, 57 CONTROL_ACTUATOR_COUNT_MISMATCH -> ``actuator_count_mismatch``;
  anything else from the server -> ``robot_error``; a client-side failure
  (transport) -> ``connection_lost``. Per-period calls carry
  ``timeout_ms`` = the loop deadline.
* Camera: ``kortex`` uses the OpenCV camera (:mod:`drivers.opencv_camera`)
  unless ``camera.kind`` is set explicitly (``analytic`` then servos on a
  virtual target: a bring-up mode); ``kortex-fake`` uses the analytic camera
  on a virtual target placed at fMo = fMc(q0) . cMo0.

Both drivers report ``simulated=False``: the fake stands in for the real arm,
and the safety supervisor must treat both alike (speed limits always
enforced, 5 deg position margins by default).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from drivers.kortex.transport import KortexApi, load_kortex_api
from spjctl.config import ConfigError, RunConfig
from spjctl.driver import DriverInfo, Observation
from spjctl.geometry import inv_h
from spjctl.rate import Clock, MonotonicClock
from spjctl.safety import SafetyStop
from spjctl.target import Target

Array = np.ndarray

#: Kortex SubErrorCodes -> (named stop reason, Kortex name).
SUB_CODES: dict[int, tuple[str, str]] = {
    22: ("robot_fault", "ROBOT_IN_FAULT"),
    25: ("emergency_stop", "ROBOT_IN_EMERGENCY_STOP"),
    57: ("actuator_count_mismatch", "CONTROL_ACTUATOR_COUNT_MISMATCH"),
    60: ("speed_rejected", "CONTROL_LARGE_SPEED"),
    75: ("wrong_servoing_mode", "WRONG_SERVOING_MODE"),
    131: ("timeout", "METHOD_TIMEOUT"),
}


class KortexFailure(SafetyStop):
    """A robot-side failure with its Kortex error and sub-error codes."""

    def __init__(self, reason: str, detail: str, code: int | None = None, sub_code: int | None = None) -> None:
        super().__init__(reason, detail)
        self.code = code
        self.sub_code = sub_code


def map_server_error(exc: Any, method: str) -> KortexFailure:
    code, sub = int(exc.get_error_code()), int(exc.get_error_sub_code())
    reason, name = SUB_CODES.get(sub, ("robot_error", "sub-code"))
    return KortexFailure(reason, f"{method}: {name} (error {code}, sub-code {sub})", code, sub)


def to_wire_deg(qdot: Array, limit: Array) -> Array:
    """rad/s -> deg/s as float32, clipped to ``limit`` (rad/s), rounded toward zero."""
    deg = np.degrees(np.clip(np.asarray(qdot, dtype=np.float64), -limit, limit))
    f = deg.astype(np.float32)
    over = np.abs(f.astype(np.float64)) > np.abs(deg)
    f[over] = np.nextafter(f[over], np.float32(0.0))
    return f


def unwrap_start(raw: Array, q_ref: Array, q_min: Array, q_max: Array) -> Array:
    """First reading: per joint, the raw + 2 pi k within the limits nearest q_ref."""
    q = np.empty_like(raw)
    for i, (r, ref, lo, hi) in enumerate(zip(raw, q_ref, q_min, q_max, strict=True)):
        cands = r + 2.0 * math.pi * np.arange(-3, 4)
        inside = cands[(cands >= lo) & (cands <= hi)]
        pool = inside if inside.size else cands
        q[i] = pool[np.argmin(np.abs(pool - ref))]
    return q


def _wrap_pi(a: Array) -> Array:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class KortexArm:
    """One session with a Kortex base: connect, feedback, joint speeds, stop, close."""

    def __init__(self, api: KortexApi, cfg: RunConfig, n_model: int) -> None:
        self.api = api
        rc = cfg.robot
        self.where = f"{rc.ip}:{rc.port}"
        self.n = n_model
        self.errors: list[str] = []
        self.moving = False
        # Per-period calls must not outlast the loop deadline; stop/close get the connection timeout.
        self.opts = api.RouterClientSendOptions()
        self.opts.timeout_ms = max(1, math.ceil(cfg.loop.deadline_factor * cfg.loop.dt * 1000.0))
        self.slow_opts = api.RouterClientSendOptions()
        self.slow_opts.timeout_ms = rc.connection_timeout_ms
        timeout_s = rc.connection_timeout_ms / 1000.0
        try:
            api.probe(rc.ip, rc.port, timeout_s)
        except OSError as exc:
            raise ConfigError(
                f"robot.ip: cannot reach a Kortex arm at {self.where} within {rc.connection_timeout_ms} ms "
                f"(robot.connection_timeout_ms): {exc}"
            ) from None
        self.transport = api.TCPTransport()
        self.router = api.RouterClient(self.transport, self._on_router_error)
        self.session = None
        try:
            self.transport.connect(rc.ip, rc.port)
            info = api.Session_pb2.CreateSessionInfo()
            info.username = rc.username
            info.password = rc.password
            info.session_inactivity_timeout = rc.session_timeout_ms  # ms
            info.connection_inactivity_timeout = rc.connection_timeout_ms  # ms
            session = api.SessionManager(self.router)
            session.CreateSession(info)
            self.session = session
            self.base = api.BaseClient(self.router)
            self.cyclic = api.BaseCyclicClient(self.router)
            mode = api.Base_pb2.ServoingModeInformation()
            mode.servoing_mode = api.Base_pb2.SINGLE_LEVEL_SERVOING
            self.base.SetServoingMode(mode, options=self.slow_opts)
            count = int(self.base.GetActuatorCount(options=self.slow_opts).count)
        except api.KServerException as exc:
            self.close()
            f = map_server_error(exc, "connect")
            if f.sub_code in (15, 16):
                raise ConfigError(f"robot.username/robot.password: refused by the arm at {self.where}") from None
            raise ConfigError(f"robot.ip: the arm at {self.where} refused the session: {f.detail}") from None
        except Exception as exc:
            self.close()
            raise ConfigError(f"robot.ip: cannot open a Kortex session at {self.where}: {exc}") from None
        if count != n_model:
            self.close()
            raise ConfigError(
                f"robot.ip: the arm at {self.where} has {count} actuators but the kinematic model has "
                f"{n_model} joints (every joint-speed command would be refused: sub-code 57 "
                f"CONTROL_ACTUATOR_COUNT_MISMATCH)"
            )

    def _on_router_error(self, exc: Any) -> None:
        self.errors.append(str(exc))

    def _call(self, method: str, fn: Callable[..., Any], *args: Any, **kw: Any) -> Any:
        try:
            return fn(*args, **kw)
        except self.api.KServerException as exc:
            raise map_server_error(exc, method) from None
        except Exception as exc:
            raise KortexFailure("connection_lost", f"{method}: {type(exc).__name__}: {exc}") from None

    def positions_deg(self) -> Array:
        fb = self._call("RefreshFeedback", self.cyclic.RefreshFeedback, options=self.opts)
        act = fb.actuators
        if len(act) != self.n:
            raise KortexFailure(
                "actuator_count_mismatch", f"feedback has {len(act)} actuators, the model {self.n}", None, 57
            )
        return np.array([a.position for a in act], dtype=np.float64)

    def send_speeds_deg(self, deg: Array) -> None:
        msg = self.api.Base_pb2.JointSpeeds()
        for i, v in enumerate(deg):  # every joint, every time: a missing one is sub-code 57
            js = msg.joint_speeds.add()
            js.joint_identifier = i
            js.value = float(v)
            js.duration = 0
        self._call("SendJointSpeedsCommand", self.base.SendJointSpeedsCommand, msg, options=self.opts)
        self.moving = bool(np.any(deg != 0.0))

    def stop(self) -> None:
        self._call("Stop", self.base.Stop, options=self.slow_opts)
        self.moving = False

    def close(self) -> None:
        """Stop if still moving, close the session and the transport (best effort)."""
        if self.moving:
            try:
                self.stop()
            except Exception as exc:
                self.errors.append(f"Stop at close: {exc}")
        steps: list[tuple[str, Callable[[], Any]]] = []
        if self.session is not None:
            steps.append(("CloseSession", lambda: self.session.CloseSession(self.slow_opts)))
        steps.append(("SetActivationStatus", lambda: self.router.SetActivationStatus(False)))
        steps.append(("disconnect", self.transport.disconnect))
        for name, fn in steps:
            try:
                fn()
            except Exception as exc:
                self.errors.append(f"{name}: {exc}")
        self.session = None


class KortexDriver:
    """Driver (spjctl.driver) over a Kortex arm: Jaco-2 kinematics and a camera."""

    def __init__(
        self, cfg: RunConfig, api: KortexApi, clock: Clock, camera_kind: str, fake: Any = None
    ) -> None:
        from drivers.models import jaco2

        self.model = jaco2
        self.clock = clock  # the supervisor paces the loop on it (the arm runs in its time)
        self.fake = fake  # the fake arm, when there is one (tests read its record)
        n = jaco2.CHAIN.n
        lo, hi = jaco2.joint_limits()
        hw = np.asarray(jaco2.SPEED_LIMIT, dtype=np.float64)
        qdot_max = hw.copy()
        if cfg.robot.speed_limit is not None:
            want = np.broadcast_to(np.asarray(cfg.robot.speed_limit, dtype=np.float64), (n,))
            qdot_max = np.minimum(want, hw)  # a config can lower the arm's limits, never raise them
        self.info = DriverInfo(
            name=cfg.driver,
            n_joints=n,
            q_min=lo,
            q_max=hi,
            qdot_max=qdot_max,
            eMc=jaco2.EMC,
            roll_joint=jaco2.ROLL_JOINT,
            simulated=False,
        )
        target = Target(cfg)
        if cfg.inject.active():
            raise ConfigError(f"inject: errors are injected into the simulator drivers only, not {cfg.driver}")
        if camera_kind == "opencv" and cfg.camera.depth == "true":
            raise ConfigError("camera.depth: true needs a simulated camera (an OpenCV camera estimates depth)")
        from drivers.cameras import camera_intrinsics
        from drivers.inject import Injector

        # Depth source only (camera.depth): estimated, the camera's own, unless desired is asked for.
        self.inject = Injector(cfg, camera_intrinsics(cfg, jaco2.INTRINSICS_640), jaco2.EMC, target)
        if camera_kind == "opencv":
            from drivers.opencv_camera import OpenCvCamera

            self.camera: Any = OpenCvCamera(cfg, target.points_o)
        elif camera_kind == "analytic":
            from drivers.cameras import AnalyticCamera, camera_intrinsics

            self.camera = AnalyticCamera(
                target.points_o,
                camera_intrinsics(cfg, jaco2.INTRINSICS_640),
                cfg.camera.noise_px,
                cfg.camera.pose_source,
                cfg.seed,
                cfg.camera.fov,
            )
        else:
            raise ConfigError(f"camera.kind: {camera_kind!r} is not available with driver {cfg.driver}")
        self.virtual = camera_kind == "analytic"
        self.arm: KortexArm | None = None
        try:
            self.arm = KortexArm(api, cfg, n)
            q_ref = np.asarray(cfg.robot.q0, dtype=np.float64) if cfg.robot.q0 is not None else jaco2.Q0
            raw = np.radians(self.arm.positions_deg())
            self.q = unwrap_start(raw, q_ref, lo, hi)
        except BaseException:
            self.close()
            raise
        self._raw = raw
        self.t0 = clock.now()
        # The virtual target sits where cMo0 puts it from the start pose.
        self.fMo = self._fMc(self.q) @ target.cMo0

    def _fMc(self, q: Array) -> Array:
        return self.model.CHAIN.fMe(q) @ self.model.EMC

    def read(self) -> Observation:
        assert self.arm is not None
        raw = np.radians(self.arm.positions_deg())
        self.q = self.q + _wrap_pi(raw - self._raw)
        self._raw = raw
        t = self.clock.now() - self.t0
        if self.virtual:
            fMc = self._fMc(self.q)
            r = self.camera.observe(fMc, self.fMo)
            if not self.inject.passthrough:
                r = self.inject(r, fMc, self.fMo)
            return Observation(
                t=t, q=self.q.copy(), s=r.s, Z=r.Z, cMo=r.cMo, valid=r.valid, reason=r.reason,
                cMo_true=inv_h(fMc) @ self.fMo, fMc_true=fMc, fMo_true=self.fMo, image=r.image,
                corners_px=r.corners_px,
            )
        r = self.camera.observe(None, None)
        if not self.inject.passthrough:
            r = self.inject(r, None, None)
        return Observation(
            t=t, q=self.q.copy(), s=r.s, Z=r.Z, cMo=r.cMo, valid=r.valid, reason=r.reason, image=r.image,
            corners_px=r.corners_px,
        )

    def eJe(self, q: Array) -> Array:
        return self.model.CHAIN.eJe(q)

    def write(self, qdot: Array) -> None:
        assert self.arm is not None
        self.arm.send_speeds_deg(to_wire_deg(qdot, self.info.qdot_max))

    def stop(self) -> None:
        if self.arm is not None:
            self.arm.stop()

    def close(self) -> None:
        if self.arm is not None:
            self.arm.close()
            self.arm = None
        close = getattr(self.camera, "close", None) if hasattr(self, "camera") else None
        if close is not None:
            close()


def camera_kind(cfg: RunConfig, default: str) -> str:
    """camera.kind when set explicitly, else the driver's default (recorded in the config)."""
    if "kind" in cfg.camera.model_fields_set:
        return cfg.camera.kind
    cfg.camera.kind = default  # type: ignore[assignment]  # so the log says what was used
    return default


def make_kortex(cfg: RunConfig) -> KortexDriver:
    """Entry point ``kortex``: a real arm through ``kortex_api`` (real time always)."""
    api = load_kortex_api()
    return KortexDriver(cfg, api, MonotonicClock(), camera_kind(cfg, "opencv"))
