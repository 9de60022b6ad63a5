"""Robot models as data (:class:`RobotModel`): ``get_model(name)``.

Each model module imports nothing but math (NumPy, :mod:`spjctl.geometry`,
:mod:`spjctl.kinematics`): a config check, the URDF writer, the simulator
and the Kortex adapter all read the same facts without building a driver.

    >>> from drivers.models import get_model
    >>> m = get_model("gen3")
    >>> m.n, m.limits("hardware"), m.qdot_max, m.eMc, m.q0
"""

from __future__ import annotations

import importlib

from drivers.models.robot import RobotModel

#: Model name -> (module, attribute).
_MODELS: dict[str, tuple[str, str]] = {
    "viper850": ("drivers.models.viper850", "MODEL"),
    "jaco2": ("drivers.models.jaco2", "MODEL"),
    "gen3": ("drivers.models.gen3", "GEN3"),
    "gen3-6dof": ("drivers.models.gen3", "GEN3_6DOF"),
}
MODEL_NAMES: tuple[str, ...] = tuple(_MODELS)

#: The model each simulator entry point simulates (``robot.model`` unset).
SIM_DRIVER_MODELS: dict[str, str] = {
    "viper850-sim": "viper850",
    "jaco2-sim": "jaco2",
    "gen3-sim": "gen3",
    "gen3-6dof-sim": "gen3-6dof",
}


def get_model(name: str) -> RobotModel:
    """The model called ``name``; KeyError naming the known ones."""
    try:
        module, attr = _MODELS[name]
    except KeyError:
        raise KeyError(f"unknown robot model {name!r}; known models: {', '.join(MODEL_NAMES)}") from None
    return getattr(importlib.import_module(module), attr)


__all__ = ["MODEL_NAMES", "SIM_DRIVER_MODELS", "RobotModel", "get_model"]
