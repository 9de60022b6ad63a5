"""One PyBullet simulator for any robot model (DIRECT mode): entry points ``sim``, ``<model>-sim``.

Truth is the float64 kinematic model (:class:`drivers.models.RobotModel`):
the camera pose the camera sees from, the link poses and hence the target's
projection are fMe(q) eMc in float64. PyBullet is the scene: the arm built
from the model's URDF (``drivers/urdf/``), set to q whenever something
looks at it (:meth:`SimDriver.scene_link_pose`, the end of an episode); its ``getLinkState`` returns
float32 numbers (measured on the Viper850: a 1e-10 rad move of joint 1 leaves
PyBullet's camera position unchanged where the model moves it 5.3e-11 m, and
PyBullet's positions are up to 5.9e-8 m off the model over 200 random
configurations), which is why it is not the truth: with it, ESM at exactly
180 deg never left its equilibrium, where a float64 simulation leaves it by
round-off after a few steps and converges in 554 iterations (ViSP's C++: 558).
The tests check that PyBullet agrees with the model to float32 precision.

Joint motion is kinematic integration q <- q + q_dot dt (ViSP's simulator
does the same). The camera (analytic or rendered) takes its intrinsics and
mounting from here: the model's defaults unless the config gives them.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import numpy as np

from drivers._pybullet import pb
from drivers.cameras import AnalyticCamera, SimCamera, camera_intrinsics
from drivers.inject import Injector
from drivers.models import SIM_DRIVER_MODELS, RobotModel, get_model
from drivers.urdf_gen import urdf_path, urdf_text
from spjctl import native
from spjctl.config import ConfigError, RunConfig
from spjctl.driver import DriverInfo, DriverModel, Observation, described_by
from spjctl.geometry import homogeneous, inv_h
from spjctl.kinematics import DHChain
from spjctl.native import dh_params
from spjctl.target import Target

Array = np.ndarray


class PyBulletArm:
    """A URDF arm in its own PyBullet DIRECT client.

    ``pybullet.connect`` costs ~15 ms and ``loadURDF`` ~3 ms, more than a whole
    simulated episode's loop: a closed arm's client goes back to a per-process
    pool and the next arm of the same URDF reuses it. Nothing carries over: the
    simulation is kinematic, and every driver sets all joints before reading.
    """

    _pool: ClassVar[dict[str, list[tuple[int, int]]]] = {}

    def __init__(self, urdf: Path) -> None:
        self._key = str(Path(urdf).resolve())
        free = self._pool.get(self._key)
        while free:
            client, body = free.pop()
            if pb.isConnected(client):
                self.client, self.body = client, body
                break
        else:
            self.client = pb.connect(pb.DIRECT)
            self.body = pb.loadURDF(str(urdf), useFixedBase=True, physicsClientId=self.client)
        self.joints: list[int] = []
        self.links: dict[str, int] = {}
        for j in range(pb.getNumJoints(self.body, physicsClientId=self.client)):
            info = pb.getJointInfo(self.body, j, physicsClientId=self.client)
            if info[2] == pb.JOINT_REVOLUTE:
                self.joints.append(j)
            self.links[info[12].decode()] = j

    def set_q(self, q: Array) -> None:
        # One call for all joints (one round trip into PyBullet instead of n).
        pb.resetJointStatesMultiDof(
            self.body, self.joints, [[float(qi)] for qi in q], physicsClientId=self.client
        )

    def get_q(self) -> Array:
        states = pb.getJointStates(self.body, self.joints, physicsClientId=self.client)
        return np.array([s[0] for s in states])

    def link_pose(self, name: str) -> Array:
        """World pose (4x4) of a URDF link frame, as PyBullet has it (float32 precision)."""
        st = pb.getLinkState(
            self.body, self.links[name], computeForwardKinematics=True, physicsClientId=self.client
        )
        R = np.array(pb.getMatrixFromQuaternion(st[5])).reshape(3, 3)
        return homogeneous(R, np.array(st[4]))

    def close(self) -> None:
        """Give the client back to the pool (``disconnect()`` ends it for good)."""
        if self.client >= 0 and pb.isConnected(self.client):
            self._pool.setdefault(self._key, []).append((self.client, self.body))
        self.client = -1

    def disconnect(self) -> None:
        if self.client >= 0 and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = -1


_CHECKED: dict[str, tuple[RobotModel, Path]] = {}


def _checked_urdf(model: RobotModel) -> Path:
    """The model's committed URDF, once per process: it must be the one the model generates.

    A missing, damaged or stale file (the model changed, the URDF was not regenerated) would
    make PyBullet's scene disagree with the model, or PyBullet print C++ errors: one line instead.
    """
    hit = _CHECKED.get(model.urdf_file)
    if hit is not None and hit[0] is model:
        return hit[1]
    path = urdf_path(model)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the URDF of model {model.name}: {exc.strerror}") from None
    if text != urdf_text(model):
        raise ConfigError(
            f"{path}: not the URDF model {model.name} generates (damaged or stale); "
            "regenerate with python -m drivers.urdf_gen"
        )
    _CHECKED[model.urdf_file] = (model, path)
    return path


def resolve_model(cfg: RunConfig) -> RobotModel:
    """The model a simulator driver simulates: ``robot.model``, else the entry point's own.

    ``<model>-sim`` names its model; a different ``robot.model`` with it is a
    contradiction (use driver ``sim``). Bad names: :class:`ConfigError`.
    """
    own = SIM_DRIVER_MODELS.get(cfg.driver)
    name = cfg.robot.model or own or "viper850"
    if own is not None and cfg.robot.model is not None and cfg.robot.model != own:
        raise ConfigError(
            f"robot.model: {cfg.robot.model} contradicts driver {cfg.driver} (simulates {own}); "
            f"use driver sim or {cfg.robot.model}-sim"
        )
    try:
        return get_model(name)
    except KeyError as exc:
        raise ConfigError(f"robot.model: {exc.args[0]}") from None


def model_limits(cfg: RunConfig, model: RobotModel) -> tuple[Array, Array]:
    try:
        return model.limits(cfg.robot.joint_limits)
    except KeyError as exc:
        raise ConfigError(f"robot.joint_limits: {exc.args[0]}") from None


class SimDriver:
    """Driver over a float64 kinematic model, its PyBullet scene and a simulated camera."""

    def __init__(self, cfg: RunConfig, model: RobotModel, name: str | None = None) -> None:
        self.model = model
        self.chain = model.chain
        self.eMc = model.eMc
        self.dt = cfg.loop.dt
        n = model.n
        q0 = np.asarray(cfg.robot.q0, dtype=float) if cfg.robot.q0 is not None else model.q0.copy()
        if q0.shape != (n,):
            raise ConfigError(f"robot.q0: model {model.name} has {n} joints, got {q0.size} values")
        q_min, q_max = model_limits(cfg, model)
        qdot_max = model.qdot_max.copy()
        if cfg.robot.speed_limit is not None:
            want = np.asarray(cfg.robot.speed_limit, dtype=float)
            if want.ndim == 1 and want.shape != (n,):
                raise ConfigError(f"robot.speed_limit: model {model.name} has {n} joints, got {want.size} values")
            qdot_max = np.broadcast_to(want, (n,)).copy()
        self.target = Target(cfg)
        intr = camera_intrinsics(cfg, model.intrinsics_640)
        # Depth source and the errors of a simulation study (inject.*): what the controller is
        # told (eMc, intrinsics, s*) can differ from the simulated truth (self.eMc, the model's).
        self.inject = Injector(cfg, intr, model.eMc, self.target)
        self.info = DriverInfo(
            name=name or f"{model.name}-sim",
            n_joints=n,
            q_min=q_min,
            q_max=q_max,
            qdot_max=qdot_max,
            eMc=self.inject.eMc,
            roll_joint=model.roll_joint,
            s_star=self.inject.s_star,
            kinematics=model.chain,
            feature_noise=self.inject.feature_noise(self._noise_px(cfg)),
            injected=self.inject.injected,
            urdf=urdf_text(model),  # the committed file's text (checked just below)
            intrinsics=(intr.px, intr.py, intr.u0, intr.v0, intr.width, intr.height),
        )
        self.arm = PyBulletArm(_checked_urdf(model))
        self.q = q0
        self._scene_q: Array | None = None  # q the PyBullet arm was last set to
        self._eJe: Array | None = None  # eJe at _eJe_q, computed with the pose in read()
        self._eJe_q: list[float] | None = None
        self.t = 0.0
        self.fMo = self.fMc(self.q) @ self.target.cMo0
        self.sync_scene()
        self.camera: SimCamera
        if cfg.camera.kind == "analytic":
            self.camera = AnalyticCamera(
                self.target.points_o, intr, cfg.camera.noise_px, cfg.camera.pose_source, cfg.seed, cfg.camera.fov,
                self.inject.believed,
            )
        elif cfg.camera.kind == "rendered":
            from drivers.rendered_camera import RenderedCamera

            self.camera = RenderedCamera(self.arm.client, self.fMo, intr, cfg, self.inject.believed)
        else:
            raise ConfigError(f"camera.kind: {cfg.camera.kind!r} is not available in simulation")
        self._analytic = isinstance(self.camera, AnalyticCamera)
        # The analytic camera on a DH chain: the iteration's truth in one compiled call when it is
        # exact here (spjctl.native; the same numbers as the Python path below).
        self._view: tuple[Array, ...] | None = None
        if self._analytic and isinstance(self.chain, DHChain) and native.available():
            scale, offset = self.camera.pixel_map  # type: ignore[attr-defined]
            self._view = tuple(np.ascontiguousarray(a, dtype=np.float64) for a in (
                dh_params(self.chain), self.chain.tool, self.eMc, self.fMo, self.target.points_o, scale, offset))

    def fMc(self, q: Array) -> Array:
        """Camera pose (float64 model): the truth the camera sees from."""
        return self.chain.fMe_eJe(q)[0] @ self.eMc

    def sync_scene(self) -> None:
        """Put the PyBullet arm at q (the scene follows the model; it never leads it)."""
        if self._scene_q is None or not np.array_equal(self._scene_q, self.q):
            self.arm.set_q(self.q)
            self._scene_q = self.q

    def scene_link_pose(self, link: str) -> Array:
        """A link's pose as PyBullet has it (float32), the arm synced to q first."""
        self.sync_scene()
        return self.arm.link_pose(link)

    @staticmethod
    def _noise_px(cfg: RunConfig) -> float:
        """Pixel noise of the camera's model: the analytic camera's injected noise, the rendered
        camera's measured corner error."""
        if cfg.camera.kind == "analytic":
            return cfg.camera.noise_px
        from drivers.rendered_camera import CORNER_NOISE_PX

        return CORNER_NOISE_PX

    def read(self) -> Observation:
        # One pass over the joints gives the camera pose and eJe at this q; the loop asks for
        # eJe(obs.q) next, which is then a look-up (driver.read and driver.eJe were 66 + 40 us).
        q = self.q
        got = None if self._view is None else self._compiled_view(q)
        if got is not None:
            self._eJe, fMc, cMo_true, s, Z, uv = got
            self._eJe_q = q.tolist()
            r = self.camera.observe_projected(s, Z, cMo_true, uv)  # type: ignore[attr-defined]
        else:
            fMe, self._eJe = self.chain.fMe_eJe(q)
            self._eJe_q = q.tolist()  # the key of the cached eJe: eJe(obs.q) is a look-up
            fMc = fMe @ self.eMc
            cMo_true = inv_h(fMc) @ self.fMo
            if self._analytic:  # the analytic camera projects from cMo_true: computed once, here
                r = self.camera.observe(fMc, self.fMo, cMo_true)
            else:
                r = self.camera.observe(fMc, self.fMo)
        if not self.inject.passthrough:
            r = self.inject(r, fMc, self.fMo)
        return Observation(
            t=self.t,
            q=q.copy(),
            s=r.s,
            Z=r.Z,
            cMo=r.cMo,
            valid=r.valid,
            reason=r.reason,
            cMo_true=cMo_true,
            fMc_true=fMc,
            fMo_true=self.fMo,
            image=r.image,
            corners_px=r.corners_px,
        )

    def _compiled_view(self, q: Array) -> tuple[Array, ...] | None:
        """(eJe, fMc, cMo_true, s, Z, uv) at q from spjctl.native, None when q is not n contiguous
        float64 numbers (the Python path then takes it, or refuses it as it always did)."""
        v = self._view
        try:
            return native.view(v[0], q, *v[1:])  # type: ignore[index]
        except TypeError:
            return None

    def eJe(self, q: Array) -> Array:
        """eJe(q): the one read() computed with the pose when q is the q it read (compared by
        value, so a q changed in place is not mistaken for it), else computed for q."""
        key = q.tolist() if type(q) is np.ndarray else None
        if self._eJe is not None and key == self._eJe_q:  # float lists compare like array_equal
            return self._eJe.copy()
        return self.chain.eJe(q)

    def write(self, qdot: Array) -> None:
        # The PyBullet arm follows lazily (sync_scene): nothing in the loop reads it,
        # and setting it is ~half the cost of a simulated iteration's kinematics.
        self.q = self.q + np.asarray(qdot, dtype=float) * self.dt
        self.t += self.dt

    def stop(self) -> None:
        pass  # kinematic simulation: nothing moves between writes

    def close(self) -> None:
        close_camera = getattr(self.camera, "close", None)  # the rendered camera has its own client
        if close_camera is not None:
            close_camera()
        self.sync_scene()
        self.arm.close()


def describe(cfg: RunConfig) -> DriverModel:
    """What make_sim will simulate (no PyBullet client): for the config checks at load."""
    model = resolve_model(cfg)
    lo, hi = model_limits(cfg, model)
    return DriverModel(model.name, model.n, lo, hi, model.qdot_max.copy(), model.q0.copy(), simulated=True)


@described_by(describe)
def make_sim(cfg: RunConfig) -> SimDriver:
    """Entry points ``sim`` (model = ``robot.model``, default viper850) and ``<model>-sim``."""
    model = resolve_model(cfg)
    name = cfg.driver if cfg.driver in SIM_DRIVER_MODELS else f"{model.name}-sim"
    return SimDriver(cfg, model, name=name)
