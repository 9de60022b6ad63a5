"""Compatibility alias: the recording code lives in the :mod:`spjctl.record` package."""

from spjctl.record import *  # noqa: F403
from spjctl.record import __all__  # noqa: F401
