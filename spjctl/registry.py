"""The driver registry: factories found by name in the ``spjctl.drivers`` entry-point group,
and what a factory says it will build (:class:`DriverModel`) before it is built.

It sits below :mod:`spjctl.config` and :mod:`spjctl.driver` (it imports neither), so the
config can check values against a driver's model without an import circle.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from typing import Any

import numpy as np

Array = np.ndarray

ENTRY_POINT_GROUP = "spjctl.drivers"

#: ``(RunConfig) -> Driver`` (typed loosely here: this module is below the config).
DriverFactory = Callable[[Any], Any]


@dataclass(frozen=True)
class DriverModel:
    """What a driver will be, known without building it (no simulator client, no connection).

    ``qdot_max`` is the arm's own per-joint speed limit (rad/s), before any
    ``robot.speed_limit``; ``q0`` the start pose used when ``robot.q0`` is unset.
    """

    name: str  # the kinematic model's name (viper850, jaco2, gen3, ...)
    n_joints: int
    q_min: Array  # rad (-inf for a continuous joint)
    q_max: Array  # rad
    qdot_max: Array  # rad/s
    q0: Array  # rad
    simulated: bool


DriverDescriber = Callable[[Any], DriverModel]


def described_by(describe: DriverDescriber) -> Callable[[DriverFactory], DriverFactory]:
    """Decorator: attach ``describe(cfg) -> DriverModel`` to a driver factory."""

    def attach(factory: DriverFactory) -> DriverFactory:
        factory.describe = describe  # type: ignore[attr-defined]
        return factory

    return attach


class UnknownDriverError(LookupError):
    pass


@functools.cache
def _entry_points() -> dict[str, EntryPoint]:
    # Scanning installed distributions costs ~1.5 ms: once per process, not per episode.
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def available_drivers() -> dict[str, str]:
    """Installed drivers: name -> 'module:attr'."""
    return {name: ep.value for name, ep in _entry_points().items()}


def load_driver_factory(name: str) -> DriverFactory:
    eps = _entry_points()
    if name not in eps:
        known = ", ".join(sorted(eps)) or "(none installed)"
        raise UnknownDriverError(f"unknown driver {name!r}; known drivers: {known}")
    return eps[name].load()


def describe_driver(cfg: Any) -> DriverModel | None:
    """The model of ``cfg.driver`` (None when its factory does not describe itself)."""
    describe = getattr(load_driver_factory(cfg.driver), "describe", None)
    return None if describe is None else describe(cfg)


