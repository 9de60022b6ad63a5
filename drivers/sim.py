"""PyBullet simulation of an arm with an eye-in-hand camera (DIRECT mode).

PyBullet holds the world: the arm built from its URDF, the camera link, the
target. Joint motion is kinematic integration q <- q + q_dot dt (ViSP's
simulator does the same), written with resetJointState. The camera pose the
camera sees from is PyBullet's link pose, so the URDF is what the controller's
DH model is tested against, not the model itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from drivers._pybullet import pb
from drivers.cameras import AnalyticCamera, SimCamera, camera_intrinsics
from drivers.inject import Injector
from spjctl.config import RunConfig
from spjctl.driver import DriverInfo, Observation
from spjctl.geometry import homogeneous, inv_h
from spjctl.kinematics import DHChain
from spjctl.target import Target

Array = np.ndarray



@dataclass(frozen=True)
class ArmModel:
    name: str
    urdf: Path
    chain: DHChain
    eMc: Array
    q_min: Array
    q_max: Array
    qdot_max: Array
    q0: Array
    roll_joint: int
    intrinsics_640: tuple[float, float, float, float]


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
        """World pose (4x4) of a URDF link frame."""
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


class SimDriver:
    """Driver over a PyBullet arm and a simulated camera (analytic or rendered)."""

    def __init__(self, cfg: RunConfig, model: ArmModel) -> None:
        self.model = model
        self.dt = cfg.loop.dt
        self.arm = PyBulletArm(model.urdf)
        q0 = np.asarray(cfg.robot.q0, dtype=float) if cfg.robot.q0 is not None else model.q0.copy()
        if q0.shape != (model.chain.n,):
            raise ValueError(f"robot.q0 needs {model.chain.n} values, got {q0.size}")
        qdot_max = model.qdot_max
        if cfg.robot.speed_limit is not None:
            qdot_max = np.broadcast_to(np.asarray(cfg.robot.speed_limit, dtype=float), qdot_max.shape).copy()
        self.target = Target(cfg)
        intr = camera_intrinsics(cfg, model.intrinsics_640)
        # Depth source and the errors of a simulation study (inject.*): what the controller is
        # told (eMc, intrinsics, s*) can differ from the simulated truth.
        self.inject = Injector(cfg, intr, model.eMc, self.target)
        self.info = DriverInfo(
            name=model.name,
            n_joints=model.chain.n,
            q_min=model.q_min,
            q_max=model.q_max,
            qdot_max=qdot_max,
            eMc=self.inject.eMc,
            roll_joint=model.roll_joint,
            s_star=self.inject.s_star,
            feature_noise=self.inject.feature_noise(cfg.camera.noise_px) if cfg.camera.kind == "analytic" else None,
            injected=self.inject.injected,
        )
        self.q = q0
        self.arm.set_q(self.q)
        self.t = 0.0
        self.fMo = self.arm.link_pose("camera") @ self.target.cMo0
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
            raise ValueError(f"camera.kind {cfg.camera.kind!r} is not available in simulation")

    def read(self) -> Observation:
        fMc = self.arm.link_pose("camera")
        r = self.camera.observe(fMc, self.fMo)
        if not self.inject.passthrough:
            r = self.inject(r, fMc, self.fMo)
        return Observation(
            t=self.t,
            q=self.q.copy(),
            s=r.s,
            Z=r.Z,
            cMo=r.cMo,
            valid=r.valid,
            reason=r.reason,
            cMo_true=inv_h(fMc) @ self.fMo,
            fMc_true=fMc,
            fMo_true=self.fMo,
            image=r.image,
            corners_px=r.corners_px,
        )

    def eJe(self, q: Array) -> Array:
        return self.model.chain.eJe(q)

    def write(self, qdot: Array) -> None:
        self.q = self.q + np.asarray(qdot, dtype=float) * self.dt
        self.arm.set_q(self.q)
        self.t += self.dt

    def stop(self) -> None:
        pass  # kinematic simulation: nothing moves between writes

    def close(self) -> None:
        close_camera = getattr(self.camera, "close", None)  # the rendered camera has its own client
        if close_camera is not None:
            close_camera()
        self.arm.close()
