"""What every measure of ``spjctl bench`` shares: the targets, timing (:func:`measure`,
:func:`measure_runs`), the machine, the configs measured, and other revisions' code
(:func:`revision_tree`, :func:`run_in_tree`, :func:`against_args`)."""

from __future__ import annotations

import gc
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import timeit
from collections.abc import Callable
from pathlib import Path
from typing import Any

from spjctl.config import RunConfig, load_config

#: ViSP 3.7.1 vpServo::computeControlLaw (4 points, MEAN, pinv, gain) on this machine (SPEC section 5).
VISP_STEP_US = 9.1

TARGETS = {
    "spj_rfm_step_us": 9.0,
    "full_step_us": 18.0,
    "episode_ms": 50.0,
    "recording_fraction": 0.10,
    "rendered_640_its": 20.0,
    "loop_iteration_us": 100.0,  # issue 13.7: one 180 deg iteration, analytic camera, recording on
}


ROBOTS = (("viper850", "viper850-sim"), ("jaco2", "jaco2-sim"))

SECTIONS = ("steps", "pinv", "loop", "rendered", "episode", "recording", "live", "replay", "batch", "engine")


# -- timing ------------------------------------------------------------------------------------


def measure(fn: Callable[[], object], repeat: int = 7, min_time: float = 0.05) -> dict[str, float]:
    """Median and minimum seconds per call of ``fn`` over ``repeat`` timeit repeats.

    Each repeat runs ``number`` calls, ``number`` chosen (autorange) so a repeat
    lasts at least ``min_time``. GC is off during a repeat, as in timeit.
    """
    timer = timeit.Timer(fn)
    number = 1
    while True:
        if timer.timeit(number) >= min_time / 4 or number >= 1 << 20:
            break
        number *= 4
    while timer.timeit(number) < min_time and number < 1 << 22:
        number *= 2
    runs = [t / number for t in timer.repeat(repeat=repeat, number=number)]
    return {"median": statistics.median(runs), "min": min(runs), "repeats": repeat, "number": number}


def measure_runs(fn: Callable[[], float], repeat: int) -> dict[str, float]:
    """Median and minimum of ``repeat`` values returned by ``fn`` (each one whole run)."""
    vals = []
    for _ in range(repeat):
        gc.collect()
        vals.append(fn())
    return {"median": statistics.median(vals), "min": min(vals), "max": max(vals), "repeats": repeat}


# -- machine -----------------------------------------------------------------------------------


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _git_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            cwd=Path(__file__).resolve().parent,
        )
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def machine_info() -> dict[str, Any]:
    from spjctl.record import versions

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    info: dict[str, Any] = {
        "cpu": _cpu_model(),
        "cores": cores,
        "machine": platform.machine(),
        "system": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "versions": versions(),
        "git_commit": _git_commit(),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    try:
        import cv2

        info["versions"]["cv2"] = cv2.__version__
    except ImportError:  # pragma: no cover
        pass
    if hasattr(os, "getloadavg"):
        info["load_average_start"] = list(os.getloadavg())
    from spjctl import native

    info["sim_truth"] = native.status()  # the simulator's compiled twin in use, or why not
    return info


# -- pieces ------------------------------------------------------------------------------------


def _config(driver: str, extra: list[str]) -> RunConfig:
    return load_config(None, [f"driver={driver}", "record.enabled=false", *extra])


def driver_available(name: str) -> bool:
    from spjctl.driver import available_drivers

    return name in available_drivers()


def _episode_cfg(extra: list[str] | None = None) -> RunConfig:
    return _config("viper850-sim", list(extra or []))


def _timed_loop(cfg: RunConfig, sink_factory: Callable[[], Any] | None = None) -> tuple[float, int, float]:
    """(seconds in run_loop, iterations, seconds of the whole episode incl. driver and sink)."""
    from spjctl.driver import make_driver
    from spjctl.loop import run_loop

    t0 = time.perf_counter()
    drv = make_driver(cfg)
    sink = sink_factory() if sink_factory else None
    try:
        t1 = time.perf_counter()
        res = run_loop(cfg, drv, sink)
        t2 = time.perf_counter()
    finally:
        if sink is not None:
            sink.close()
        drv.close()
    t3 = time.perf_counter()
    return t2 - t1, res.metrics.iterations, t3 - t0


class BenchInputError(ValueError):
    """Bad bench input (an unknown revision, a tree that cannot run the loop): one line, exit 2."""


def _repo_root() -> Path:
    return Path(__file__).resolve().parents[2]  # spjctl/bench/common.py -> the repository


def run_in_tree(tree: Path, code: str, *args: str, timeout: float = 600) -> dict[str, Any]:
    """Run ``code`` with a fresh interpreter on ``tree``'s sources (a work tree, or REV's from
    :func:`revision_tree`) and return the JSON object its last line of output prints; a failure is
    one line naming the tree."""
    env = {**os.environ, "PYTHONPATH": str(tree), "MPLBACKEND": "Agg"}
    got = subprocess.run([sys.executable, "-c", code, *args], cwd=tree, env=env, capture_output=True, text=True,
                         timeout=timeout)
    if got.returncode != 0:
        raise SystemExit(f"{tree}: {(got.stderr.strip().splitlines() or ['failed'])[-1]}")
    return json.loads(got.stdout.strip().splitlines()[-1])


def against_args(argv: list[str], usage: str, name: str, rounds: int = 4) -> tuple[str, int, str, Path]:
    """``REV [ROUNDS]`` of a paired tool's command line (tools/*_against.py): REV, the rounds, REV's
    full hash and its tree. Bad input is one line naming the tool, exit 2."""
    if len(argv) < 1:
        print(usage, file=sys.stderr)
        raise SystemExit(2)
    try:
        if len(argv) > 1:
            rounds = int(argv[1])
            if rounds < 1:
                raise ValueError
        sha, tree = revision_tree(argv[0])
    except BenchInputError as exc:  # (a ValueError too: first)
        print(f"{name}: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    except ValueError:
        print(f"{name}: ROUNDS must be a whole number >= 1 (got {argv[1]!r})", file=sys.stderr)
        raise SystemExit(2) from None
    return argv[0], rounds, sha, tree


#: Builds a tree's spjctl._native in place from its setup.py's native_extension() (without the
#: tree's pyproject.toml, which this interpreter's setuptools may not read: PEP 639 needs >= 77).
_BUILD_NATIVE = r"""
import runpy
from setuptools import Distribution
from setuptools.command.build_ext import build_ext
ext = runpy.run_path("setup.py", run_name="spjctl_bench")["native_extension"]()
cmd = build_ext(Distribution({"ext_modules": [ext]}))
cmd.inplace = 1
cmd.ensure_finalized()
cmd.run()
"""


def _build_native(tree: Path) -> None:
    """A revision's compiled module, as ``pip install -e`` builds it, so its loop runs as it would
    installed; a tree without one, or a build that fails, runs its Python path (and its worker's
    ``sim_truth`` says so)."""
    setup, done = tree / "setup.py", tree / ".native-built"
    if done.exists() or not setup.exists() or "def native_extension" not in setup.read_text(errors="replace"):
        return
    import fcntl

    with open(tree / ".native-lock", "w") as lock:  # one build per tree, whoever asks first
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            subprocess.run([sys.executable, "-c", _BUILD_NATIVE], cwd=tree, capture_output=True, timeout=600)
            done.touch()


def revision_tree(rev: str) -> tuple[str, Path]:
    """(full commit, a directory holding that commit's files), extracted once with ``git archive``.

    An archive, not a ``git worktree``: nothing is added to the repository (the other
    worktrees and their branches are untouched) and concurrent benches share the cache.
    """
    root = _repo_root()
    try:
        got = subprocess.run(
            ["git", "rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}"],
            capture_output=True, text=True, timeout=30, cwd=root,
        )
    except (OSError, subprocess.SubprocessError) as exc:
        raise BenchInputError(f"--against {rev}: git is not available ({exc})") from None
    sha = got.stdout.strip()
    if got.returncode != 0 or not sha:
        raise BenchInputError(f"--against {rev}: not a commit of the repository at {root}")
    cache = Path(tempfile.gettempdir()) / "spjctl-bench-trees"
    tree = cache / sha
    if (tree / ".complete").exists():
        _build_native(tree)  # (a tree extracted before benches built its compiled module)
        return sha, tree
    cache.mkdir(parents=True, exist_ok=True)
    part = Path(tempfile.mkdtemp(prefix=f"{sha[:12]}-", dir=cache))
    arc = subprocess.run(["git", "archive", "--format=tar", sha], capture_output=True, cwd=root, timeout=120)
    if arc.returncode != 0:
        raise BenchInputError(f"--against {rev}: git archive failed: {arc.stderr.decode(errors='replace').strip()}")
    import io
    import tarfile

    with tarfile.open(fileobj=io.BytesIO(arc.stdout)) as tar:
        tar.extractall(part, filter="data")
    _build_native(part)
    (part / ".complete").touch()
    try:
        part.rename(tree)
    except OSError:  # another bench extracted it meanwhile
        import shutil

        shutil.rmtree(part, ignore_errors=True)
    return sha, tree
