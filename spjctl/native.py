"""The compiled twin of the simulator's hot path (``spjctl._native``), used only where it is exact.

One C call computes what one simulated iteration's truth needs, the DH walk, fMe and eJe (22),
the camera pose fMc, cMo = fMc^-1 fMo and the projected points. The Python path does the same
work in about 30 us of interpreter time on the 180 deg run. The C twin gives the same numbers bit
for bit, and that is a condition of its use, not a hope:

- the walk and eJe round each operation on its own, as the Python floats of
  :mod:`spjctl.kinematics` do. It is compiled with ``-ffp-contract=off`` and calls libm's own sin
  and cos;
- NumPy's small products are OpenBLAS's: a zero accumulator and one fused multiply-add per term,
  in index order. The kernel OpenBLAS picks depends on the CPU, so :func:`available` checks it on
  this machine before the first use: random products with signed zeros, the C walk against
  :meth:`DHChain.fMe_eJe_python`, and :func:`view` against the Python path. Any difference, a missing
  build (no C compiler at install) or ``SPJCTL_NATIVE=0`` in the environment selects the Python
  path, which gives the same numbers. :func:`status` says which path runs and why.
"""

from __future__ import annotations

import os
from functools import cache
from typing import Any

import numpy as np

from spjctl.geometry import inv_h, rot_x, rot_z
from spjctl.kinematics import DHChain, DHRow, use_compiled_walk
from spjctl.target import project

Array = np.ndarray

try:
    from spjctl import _native as _c
except ImportError as exc:  # built without a compiler (setup.py: optional), or a source tree
    _c = None
    _IMPORT_ERROR = str(exc)
else:
    _IMPORT_ERROR = ""


def dh_params(chain: DHChain) -> Array:
    """A DH chain as the C walk takes it: base R (row-major) and p, then per joint (sign, offset,
    a, d, cos alpha, sin alpha): the constants :meth:`DHChain._walk` uses, the same floats."""
    return chain._native  # type: ignore[attr-defined]


def _signed(rng: np.random.Generator, shape: tuple[int, ...]) -> Array:
    """Random numbers with zeros of both signs and +-1 among them (the entries that decide a
    product's signed zeros)."""
    a = rng.normal(size=shape)
    m = rng.random(shape)
    a[m < 0.2] = 0.0
    a[(m >= 0.2) & (m < 0.3)] = -0.0
    a[(m >= 0.3) & (m < 0.4)] = np.sign(a[(m >= 0.3) & (m < 0.4)])
    return a


def _same(a: Array, b: Array) -> bool:
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _check() -> str:
    """'' when the C twin reproduces NumPy and the Python path here, else what differed."""
    rng = np.random.default_rng(20261215)
    for _ in range(100):
        A, B = _signed(rng, (4, 4)), _signed(rng, (4, 4))
        if not _same(_c.mat44(A, B), A @ B):
            return "a 4x4 product differs from NumPy's (another BLAS kernel on this CPU)"
        if not _same(_c.inv_h(A), inv_h(A)):
            return "inv_h differs from NumPy's (another BLAS kernel on this CPU)"
    for _ in range(25):  # a random 6-joint DH chain, base and tool, against DHChain
        rows = tuple(DHRow(*rng.normal(size=3), float(rng.normal()), float(rng.choice([-1.0, 1.0])))
                     for _ in range(6))
        base = np.eye(4)
        base[:3, :3] = rot_z(float(rng.normal())) @ rot_x(float(rng.normal()))
        base[:3, 3] = rng.normal(size=3)
        tool = np.eye(4)
        tool[:3, :3] = rot_x(float(rng.normal()))
        tool[:3, 3] = rng.normal(size=3)
        chain = DHChain(rows, base, tool)
        q = rng.uniform(-4.0, 4.0, size=6)
        fMe, eJe = chain.fMe_eJe_python(q)
        params = dh_params(chain)
        cf, cj = _c.fk_jacobian(params, q, tool)  # type: ignore[union-attr]
        if not (_same(cf, fMe) and _same(cj, eJe)):
            return "the DH walk differs from spjctl.kinematics (compiled with other floating-point flags?)"
        eMc, fMo = np.eye(4), np.eye(4)
        eMc[:3, 3], fMo[:3, :3], fMo[:3, 3] = rng.normal(size=3), rot_x(float(rng.normal())), rng.normal(size=3)
        pts = _signed(rng, (4, 3))
        scale, offset = rng.normal(size=2) * 500.0, rng.normal(size=2) * 300.0
        got = _c.view(params, q, tool, eMc, fMo, pts, scale, offset)
        fMc = fMe @ eMc
        cMo = inv_h(fMc) @ fMo
        with np.errstate(divide="ignore", invalid="ignore"):
            s, Z = project(cMo, pts)
            want = (eJe, fMc, cMo, s, Z, s * scale + offset)
        if not all(_same(g, w) for g, w in zip(got, want, strict=True)):
            return "the simulated view differs from the Python path"
    return ""


@cache
def _verdict() -> str:
    if _c is None:
        return f"not built ({_IMPORT_ERROR})"
    switch = os.environ.get("SPJCTL_NATIVE", "").strip()
    if switch.lower() in ("0", "off", "false", "no"):
        return f"off (SPJCTL_NATIVE={switch})"
    why = _check()
    return f"not used: {why}" if why else ""


def available() -> bool:
    """The C twin is built, not switched off, and exact on this machine (checked once). When it
    is, :class:`DHChain` gets the compiled walk too (:func:`spjctl.kinematics.use_compiled_walk`).
    Asked at set-up (drivers, pose solvers, the tie break), never per iteration."""
    ok = _verdict() == ""
    if ok:
        use_compiled_walk(_c.fk_jacobian)  # type: ignore[union-attr]
    return ok


def status() -> str:
    """Which path the simulator's truth takes, in a few words (``spjctl bench``'s header)."""
    return "C (spjctl._native, checked bit-identical)" if available() else f"Python ({_verdict()})"


def fk_jacobian(params: Array, q: Array, tool: Array) -> tuple[Array, Array]:
    return _c.fk_jacobian(params, q, tool)  # type: ignore[union-attr]


def view(params: Array, q: Array, tool: Array, eMc: Array, fMo: Array, points: Array, scale: Array,
         offset: Array) -> tuple[Any, ...]:
    """(eJe, fMc, cMo, s, Z, uv) of :func:`spjctl._native.view`."""
    return _c.view(params, q, tool, eMc, fMo, points, scale, offset)  # type: ignore[union-attr]


def pose_checked(uv: Array, rvec: Array, tvec: Array, R: Array, points: Array, K: Array,
                 max_px: float) -> Array | None:
    """drivers.cameras.PoseSolver's look at one solvePnP answer (no lens distortion): cMo, or None
    when it is not finite or reprojects a point farther than ``max_px``."""
    return _c.pose_checked(uv, rvec, tvec, R, points, K, max_px)  # type: ignore[union-attr]
