"""spjctl: Switched Part Jacobian adaptive visual servoing (SPJASM), reproducibly."""

__version__ = "0.1.0"
