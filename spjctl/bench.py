"""``spjctl bench``: reproducible timings of the control step, the loop, recording, replay, batches.

Every figure is the median of several repeats (the machine is shared and
noisy; the minimum is reported beside it), each repeat long enough to hide the
timer (timeit-style autorange). Results go to a rich table and, with
``--json``, to a file with the machine (CPU, cores, load average) and the
versions that shaped them. Nothing here is asserted: targets are printed next
to the numbers (issue 7: SPJASM roll-first step <= 9 us and a full ESM/SPJASM
step <= 18 us against ViSP's C++ 9.1 us; 180 deg episode <= 50 ms; recording
< 10 % of a loop iteration; rendered loop >= 20 it/s at 640x480).

This is a CLI-edge module: drivers come from the registry
(:func:`spjctl.driver.make_driver`), never imported by name, so core modules
still never import a driver.
"""

from __future__ import annotations

import gc
import importlib
import json
import math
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

import numpy as np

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

#: The laws of one control step: (label, config overrides, forced switching mode or None).
STEP_LAWS: list[tuple[str, list[str], int | None]] = [
    ("esm", ["controller.law=esm", "controller.gain.kind=constant", "controller.gain.lam=0.5"], None),
    ("mjp", ["controller.law=mjp", "controller.gain.kind=constant", "controller.gain.lam=0.5"], None),
    ("mesm", ["controller.law=mesm", "controller.gain.kind=constant", "controller.gain.lam=0.5"], None),
    ("jpc_current", ["controller.law=jpc_current", "controller.gain.kind=constant", "controller.gain.lam=0.5"], None),
    ("jpc_desired", ["controller.law=jpc_desired", "controller.gain.kind=constant", "controller.gain.lam=0.5"], None),
    ("spj (RFM)", ["controller.law=spjasm"], 2),
    ("spjasm (full)", ["controller.law=spjasm"], 1),
    # Table 10 laws (spjctl.laws_classic): no fast step, the fast path runs the reference.
    *(
        (name, [f"controller.law={name}", "controller.gain.kind=constant", "controller.gain.lam=0.5"], None)
        for name in ("pbvs", "ibvs_2half", "ibvs_partitioned", "ibvs_cylindrical", "hybrid_switched")
    ),
]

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
    return info


# -- pieces ------------------------------------------------------------------------------------


def _config(driver: str, extra: list[str]) -> RunConfig:
    return load_config(None, [f"driver={driver}", "record.enabled=false", *extra])


def driver_available(name: str) -> bool:
    from spjctl.driver import available_drivers

    return name in available_drivers()


def bench_steps(repeat: int, roll_deg: float = 140.0) -> list[dict[str, Any]]:
    """One Controller.step per law, reference (spjctl.laws) vs fast path, on a real 4-point state.

    The state is the first observation of a ``roll_deg`` scenario on each arm;
    the switching laws are held in the mode named (latched switching keeps it).
    """
    from spjctl.controller import SIGMA_FULL, SIGMA_RFM
    from spjctl.driver import make_driver
    from spjctl.loop import build_controller
    from spjctl.target import Target

    rows: list[dict[str, Any]] = []
    for robot, drv_name in ROBOTS:
        if not driver_available(drv_name):
            rows.append({"robot": robot, "skipped": f"driver {drv_name} is not installed"})
            continue
        for label, extra, mode in STEP_LAWS:
            cfg = _config(drv_name, [f"scenario.roll_deg={roll_deg}", *extra])
            drv = make_driver(cfg)
            try:
                obs = drv.read()
                eJe = drv.eJe(obs.q)
                target = Target(cfg)
                ref_cfg = cfg.model_copy(
                    update={"controller": cfg.controller.model_copy(update={"fast_path": False})}
                )
                fast = build_controller(cfg, drv, target)
                ref = build_controller(ref_cfg, drv, target)
            finally:
                drv.close()
            timings = {}
            outs = {}
            for name, ctrl in (("reference", ref), ("fast", fast)):
                if mode is not None:
                    ctrl.sigma = mode  # latched: stays in this mode at this state
                outs[name] = ctrl.step(obs.s, obs.Z, obs.cMo, eJe)
                assert mode is None or outs[name].sigma == mode
                timings[name] = measure(
                    lambda c=ctrl, o=obs, J=eJe: c.step(o.s, o.Z, o.cMo, J), repeat
                )
            diff = float(np.max(np.abs(outs["fast"].qdot - outs["reference"].qdot)))
            fast_us = timings["fast"]["median"] * 1e6
            rows.append(
                {
                    "robot": robot,
                    "n_joints": int(eJe.shape[1]),
                    "law": label,
                    "mode": {SIGMA_RFM: "rfm", SIGMA_FULL: "full"}.get(outs["fast"].sigma, "law"),
                    "reference_us": timings["reference"]["median"] * 1e6,
                    "reference_min_us": timings["reference"]["min"] * 1e6,
                    "fast_us": fast_us,
                    "fast_min_us": timings["fast"]["min"] * 1e6,
                    "speedup": timings["reference"]["median"] / timings["fast"]["median"],
                    "ratio_to_visp": fast_us / VISP_STEP_US,
                    "max_abs_diff": diff,
                    "cond": outs["fast"].cond,
                }
            )
    return rows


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


def loop_breakdown(repeat: int) -> dict[str, float]:
    """Microseconds of each call one loop iteration makes, at the 180 deg start state."""
    from spjctl.controller import SIGMA_FULL
    from spjctl.driver import make_driver
    from spjctl.laws import saturate
    from spjctl.loop import _finite, _first_out_of_limits, build_controller
    from spjctl.metrics import MetricsAccumulator
    from spjctl.safety import Supervisor
    from spjctl.sink import NullSink
    from spjctl.target import Target

    cfg = _episode_cfg()
    drv = make_driver(cfg)
    try:
        target = Target(cfg)
        obs = drv.read()
        eJe = drv.eJe(obs.q)
        fast = build_controller(cfg, drv, target)
        ref = build_controller(
            cfg.model_copy(update={"controller": cfg.controller.model_copy(update={"fast_path": False})}),
            drv,
            target,
        )
        acc = MetricsAccumulator(target.cdMo, cfg.loop.coarse_threshold)
        out = fast.step(obs.s, obs.Z, obs.cMo, eJe)
        full = build_controller(cfg, drv, target)
        full.sigma = SIGMA_FULL  # latched: the full law at this state (half of the 180 deg run)
        qmax = drv.info.qdot_max
        q = obs.q.copy()
        zero = np.zeros_like(q)
        guard = Supervisor(cfg, drv, NullSink())
        info = drv.info

        lo, hi = info.q_min.tolist(), info.q_max.tolist()

        def limit_check() -> object:  # the loop's own joint-limit look-ahead
            return _first_out_of_limits(obs.q.tolist(), out.qdot.tolist(), cfg.loop.dt, lo, hi)

        parts: dict[str, Callable[[], object]] = {
            "driver.read (float64 pose and eJe + camera + solvePnP)": drv.read,
            "driver.eJe (of the q just read)": lambda: drv.eJe(q),
            "controller.step (fast path)": lambda: fast.step(obs.s, obs.Z, obs.cMo, eJe),
            "controller.step (fast path, full law σ = 1)": lambda: full.step(obs.s, obs.Z, obs.cMo, eJe),
            "controller.step (reference)": lambda: ref.step(obs.s, obs.Z, obs.cMo, eJe),
            "metrics.observe_pose": lambda: acc.observe_pose(obs.cMo_true),
            "metrics.step": lambda: acc.step(out.sigma, out.err_norm, out.cond, out.qdot, out.qdot, False),
            "loop._finite(q, s, Z, cMo)": lambda: _finite(obs.q, obs.s, obs.Z, obs.cMo),
            "laws.saturate": lambda: saturate(out.qdot, qmax),
            "safety.limit (Supervisor)": lambda: guard.limit(out.qdot, obs),
            "safety.begin (Supervisor)": lambda: guard.begin(0),
            "safety.check_feedback (Supervisor)": lambda: guard.check_feedback(obs, len(target.points_o)),
            "safety.send (Supervisor, incl. driver.write)": lambda: _send_back(guard, drv, q, zero),
            "loop joint-limit look-ahead": limit_check,
            "driver.write (q + q_dot dt)": lambda: _write_back(drv, q, zero),
        }
        out = {name: measure(fn, max(3, repeat // 2), 0.03)["median"] * 1e6 for name, fn in parts.items()}
    finally:
        drv.close()
    out.update(_episode_costs(cfg, max(5, repeat)))
    share = out.pop("_full_law_share")
    full, rfm = out["controller.step (fast path, full law σ = 1)"], out["controller.step (fast path)"]
    out[f"full law's extra over the roll-first step (× its share, {100 * share:.0f} % of the iterations)"] = (
        (full - rfm) * share
    )
    return out


def _episode_costs(cfg: RunConfig, repeat: int) -> dict[str, float]:
    """What an episode costs once, in µs per iteration of the 180 deg run (the loop figure is
    run_loop's time / its iterations, so these count in it).

    With T(n) the median time of run_loop stopped after n iterations (a fresh driver each run, made
    outside the timing): set-up and end = 2 T(1) - T(2) with the tie break off, the tie break's
    choice at the first step = T(1) - T(1) with it off.
    """
    from spjctl.driver import make_driver
    from spjctl.loop import run_loop

    def t(extra: list[str]) -> float:
        c = _config("viper850-sim", extra)
        runs = []
        for _ in range(repeat):
            drv = make_driver(c)
            try:
                t0 = time.perf_counter()
                run_loop(c, drv)
                runs.append(time.perf_counter() - t0)
            finally:
                drv.close()
        return statistics.median(runs)

    drv = make_driver(cfg)
    try:
        m = run_loop(cfg, drv).metrics
    finally:
        drv.close()
    n = m.iterations
    off = ["controller.tie_break.kappa=0"]
    one, two, tie = t(["loop.max_iterations=1", *off]), t(["loop.max_iterations=2", *off]), t(["loop.max_iterations=1"])
    return {
        f"episode set-up and end (once per episode, ÷ {n} iterations)": (2.0 * one - two) / n * 1e6,
        f"tie break's choice, first step (once per episode, ÷ {n} iterations)": (tie - one) / n * 1e6,
        "_full_law_share": (n - m.rfm_iterations) / n,
    }


def _send_back(guard: Any, drv: Any, q: np.ndarray, zero: np.ndarray) -> None:
    drv.q = q
    guard.send(zero)


def _write_back(drv: Any, q: np.ndarray, zero: np.ndarray) -> None:
    drv.q = q  # keep the simulated arm where it is (write integrates q + 0 dt)
    drv.write(zero)


def _loop_recording_iteration(cfg: RunConfig, path: Path, info: Any) -> float:
    """Seconds per iteration of the 180 deg episode with the MCAP recorder on (``spjctl run``'s sink)."""
    from spjctl.record import McapRecorder

    s, n, _ = _timed_loop(cfg, lambda: McapRecorder(path, cfg, info))
    return s / n


def bench_loop(repeat: int, against: str | None = None) -> dict[str, Any]:
    """One loop iteration with the analytic camera: a whole 180 deg episode / its iterations.

    Measured with nothing recorded (NullSink) and with the MCAP recorder on. With ``against``
    (a git revision) both figures are measured twice, in two worker processes, one running
    this tree's code and one REV's (:func:`paired_loop`), interleaved repeat by repeat.
    """
    cfg = _episode_cfg()
    if against is not None:
        out = paired_loop(against, repeat)
        out["breakdown_us"] = loop_breakdown(repeat)
        return out
    _timed_loop(cfg)  # warm-up (imports, caches)
    iters = 0

    def one() -> float:
        nonlocal iters
        loop_s, iters, _ = _timed_loop(cfg)
        return loop_s / iters

    stats = measure_runs(one, repeat)
    from spjctl.driver import make_driver

    drv = make_driver(cfg)
    info = drv.info
    drv.close()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "loop.mcap"
        _loop_recording_iteration(cfg, path, info)  # warm-up (the writer process, encoders)
        rec = measure_runs(lambda: _loop_recording_iteration(cfg, path, info), repeat)
    return {
        "iteration_us": stats["median"] * 1e6,
        "iteration_min_us": stats["min"] * 1e6,
        "iteration_recording_us": rec["median"] * 1e6,
        "iteration_recording_min_us": rec["min"] * 1e6,
        "iterations_per_episode": iters,
        "repeats": repeat,
        "breakdown_us": loop_breakdown(repeat),
    }


# -- before/after: the same loop measurement on another revision's code -------------------------

#: Run in a child process on one tree's code (PYTHONPATH = that tree); only long-stable API
#: (load_config, make_driver, run_loop, McapRecorder) so it runs on old revisions too. Reads one
#: command a line (null | rec | fp | quit) and answers one JSON line.
_LOOP_WORKER = r"""
import gc, hashlib, json, os, sys, tempfile, time
import numpy as np
import spjctl, drivers
from spjctl.config import load_config
from spjctl.driver import make_driver
from spjctl.loop import run_loop
from spjctl.sink import NullSink

cfg = load_config(None, ["driver=viper850-sim", "record.enabled=false"])
tmp = tempfile.mkdtemp(prefix="spjctl-bench-")
path = os.path.join(tmp, "loop.mcap")


class Hash(NullSink):
    def __init__(self):
        self.h = hashlib.sha256()  # everything
        self.c = hashlib.sha256()  # what the arm did: joints and commands

    def iteration(self, rec):
        for a in (rec.obs.q, rec.obs.s, rec.obs.Z, rec.obs.cMo, rec.eJe, rec.applied):
            if a is not None:
                self.h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
        for a in (rec.obs.q, rec.applied):
            self.c.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())


def episode(kind):
    drv = make_driver(cfg)
    sink = None
    try:
        if kind == "rec":
            from spjctl.record import McapRecorder
            sink = McapRecorder(path, cfg, drv.info)
        elif kind == "fp":
            sink = Hash()
        gc.collect()
        t0 = time.perf_counter()
        c0 = time.thread_time()
        res = run_loop(cfg, drv, sink)
        c1 = time.thread_time()
        t1 = time.perf_counter()
    finally:
        if sink is not None and hasattr(sink, "close"):
            sink.close()
        drv.close()
    n = res.metrics.iterations
    out = {"s_per_it": (t1 - t0) / n, "cpu_per_it": (c1 - c0) / n, "iterations": n, "reason": res.reason}
    if kind == "fp":
        out["fingerprint"] = sink.h.hexdigest()
        out["fingerprint_commands"] = sink.c.hexdigest()
    return out


print(json.dumps({"ready": True, "spjctl": spjctl.__file__, "drivers": drivers.__file__}), flush=True)
for line in sys.stdin:
    cmd = line.strip()
    if cmd == "quit":
        break
    try:
        print(json.dumps(episode(cmd)), flush=True)
    except Exception as exc:
        print(json.dumps({"error": f"{type(exc).__name__}: {exc}"}), flush=True)
"""


class BenchInputError(ValueError):
    """Bad bench input (an unknown revision, a tree that cannot run the loop): one line, exit 2."""


def _repo_root() -> Path:
    return Path(__file__).resolve().parent.parent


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
    (part / ".complete").touch()
    try:
        part.rename(tree)
    except OSError:  # another bench extracted it meanwhile
        import shutil

        shutil.rmtree(part, ignore_errors=True)
    return sha, tree


class _LoopWorker:
    """A child process measuring loop episodes on one tree's code (see :data:`_LOOP_WORKER`)."""

    def __init__(self, tree: Path, label: str) -> None:
        self.label = label
        # cwd too: ``python -c`` puts the working directory before PYTHONPATH on sys.path.
        env = {**os.environ, "PYTHONPATH": str(tree), "MPLBACKEND": "Agg"}
        self._err = tempfile.TemporaryFile("w+")  # a file, not a pipe: a chatty child cannot block on it
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _LOOP_WORKER],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._err, text=True, env=env, cwd=tree,
        )
        hello = self._read()
        where = Path(hello.get("spjctl", "")).resolve()
        if not where.is_relative_to(tree.resolve()):
            self.close()
            raise BenchInputError(f"{label}: the worker imported spjctl from {where}, not from {tree}")

    def _read(self) -> dict[str, Any]:
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        while line and not line.startswith("{"):  # something the tree's code printed (not ours)
            line = self.proc.stdout.readline()
        if not line:
            self.proc.wait()
            self._err.seek(0)
            last = (self._err.read().strip().splitlines() or [f"exit status {self.proc.returncode}"])[-1]
            raise BenchInputError(f"{self.label}: cannot run the loop bench on this tree: {last}")
        out = json.loads(line)
        if "error" in out:
            raise BenchInputError(f"{self.label}: the loop bench failed on this tree: {out['error']}")
        return out

    def ask(self, cmd: str) -> dict[str, Any]:
        assert self.proc.stdin is not None
        self.proc.stdin.write(cmd + "\n")
        self.proc.stdin.flush()
        return self._read()

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                assert self.proc.stdin is not None
                self.proc.stdin.write("quit\n")
                self.proc.stdin.close()
                self.proc.wait(timeout=10)
            except (OSError, subprocess.SubprocessError):
                self.proc.kill()
                self.proc.wait()
        self._err.close()


def paired_loop(rev: str, repeat: int) -> dict[str, Any]:
    """The loop iteration (NullSink and recording on) of this tree ("after") and of REV ("before").

    Two worker processes, identical but for the code on their path; repeat by repeat each
    measures one episode, in alternating order (ABBA), so load drifts on the shared machine hit
    both alike. Medians of each side and the median of the per-repeat ratios after / before.
    Also a fingerprint of every iteration's q, s, Z, cMo, eJe and command on each side: equal
    means the two revisions ran the same numbers bit for bit.
    """
    sha, tree = revision_tree(rev)
    sides = {"after": _repo_root(), "before": tree}
    workers: dict[str, _LoopWorker] = {}
    try:
        for side, path in sides.items():
            workers[side] = _LoopWorker(path, "--against " + rev if side == "before" else "this tree")
        fps = {side: w.ask("fp") for side, w in workers.items()}
        vals: dict[str, dict[str, list[float]]] = {
            k: {"null": [], "rec": [], "null_cpu": [], "rec_cpu": []} for k in sides
        }
        for kind in ("null", "rec"):
            for w in workers.values():
                w.ask(kind)  # warm-up (imports, caches, the writer process)
        for i in range(repeat):
            order = ("after", "before") if i % 2 == 0 else ("before", "after")
            for kind in ("null", "rec"):
                for side in order if kind == "null" else order[::-1]:
                    got = workers[side].ask(kind)
                    vals[side][kind].append(got["s_per_it"])
                    vals[side][kind + "_cpu"].append(got["cpu_per_it"])
    finally:
        for w in workers.values():
            w.close()
    out: dict[str, Any] = {"against": rev, "against_commit": sha, "repeats": repeat}
    # The loop thread's own CPU time (time.thread_time) beside the wall clock: what the loop costs
    # without the time other processes on the shared cores take from it (the writer process's
    # CPU, on the other core, is not in it).
    for kind, key in (("null", "iteration"), ("rec", "iteration_recording"),
                      ("null_cpu", "iteration_cpu"), ("rec_cpu", "iteration_recording_cpu")):
        a, b = vals["after"][kind], vals["before"][kind]
        out[f"{key}_us"] = statistics.median(a) * 1e6
        out[f"{key}_min_us"] = min(a) * 1e6
        out[f"{key}_before_us"] = statistics.median(b) * 1e6
        out[f"{key}_before_min_us"] = min(b) * 1e6
        out[f"{key}_ratio"] = statistics.median(x / y for x, y in zip(a, b, strict=True))
    out["iterations_per_episode"] = fps["after"]["iterations"]
    out["iterations_per_episode_before"] = fps["before"]["iterations"]
    out["fingerprint"] = fps["after"]["fingerprint"]
    out["fingerprint_before"] = fps["before"]["fingerprint"]
    out["same_numbers"] = fps["after"]["fingerprint"] == fps["before"]["fingerprint"]
    # Older workers hashed everything only: their joints/commands hash is unknown (None).
    a_c, b_c = fps["after"].get("fingerprint_commands"), fps["before"].get("fingerprint_commands")
    out["same_commands"] = None if a_c is None or b_c is None else a_c == b_c
    return out


def _rendered_module() -> Any | None:
    """The rendered camera's module beside the simulated drivers (found through the registry)."""
    from spjctl.driver import load_driver_factory

    try:
        factory = load_driver_factory("viper850-sim")
        pkg = factory.__module__.rsplit(".", 1)[0]
        return importlib.import_module(f"{pkg}.rendered_camera")
    except Exception:
        return None


def bench_rendered(repeat: int, iterations: int = 40) -> dict[str, Any]:
    mod = _rendered_module()
    fn = getattr(mod, "bench_rendered_loop", None) if mod is not None else None
    if fn is None:
        return {"skipped": "drivers.rendered_camera.bench_rendered_loop is not available"}
    out: dict[str, Any] = {"iterations_per_call": iterations}
    for w, h in ((640, 480), (320, 240)):
        stats = measure_runs(lambda w=w, h=h: float(fn(w, h, iterations)), max(3, repeat // 2))
        out[f"{w}x{h}"] = {"iterations_per_s": stats["median"], "min": stats["min"], "max": stats["max"]}
    return out


def bench_episode(repeat: int) -> dict[str, Any]:
    """The whole 180 deg Viper850 episode, analytic camera, recording off."""
    from spjctl.episode import run_episode

    cfg = _episode_cfg()
    run_episode(cfg)
    loops: list[float] = []

    def whole() -> float:
        t0 = time.perf_counter()
        res, _ = run_episode(cfg)
        assert res.converged
        return time.perf_counter() - t0

    def loop_only() -> float:
        s, _, _ = _timed_loop(cfg)
        loops.append(s)
        return s

    w = measure_runs(whole, repeat)
    lo = measure_runs(loop_only, repeat)
    return {
        "episode_ms": w["median"] * 1e3,
        "episode_min_ms": w["min"] * 1e3,
        "loop_only_ms": lo["median"] * 1e3,
        "loop_only_min_ms": lo["min"] * 1e3,
        "repeats": repeat,
    }


#: The recording bench's long case: the 180 deg run held at its goal for this many iterations
#: (a threshold no float reaches), so that per-run costs (open, the final safety stop's sync)
#: weigh little and the writer process's polling reaches a steady state.
RECORDING_HELD_ITERATIONS = 1500


def _ring_rows(cfg: RunConfig) -> tuple[Any, list[np.ndarray], list[str], dict[str, Any]]:
    """The ring rows of one run of ``cfg`` as the loop writes them (layout, rows, reason
    strings, the recorder's viz), captured in a ring large enough for all of them."""
    from spjctl.driver import make_driver
    from spjctl.loop import run_loop
    from spjctl.record import recorder
    from spjctl.record.ring import HEADER_BYTES, RowLayout, RowRing
    from spjctl.target import Target

    drv = make_driver(cfg)
    try:
        layout = RowLayout(drv.info.n_joints, len(Target(cfg).points_o))
        ring = RowRing(layout, bytearray(HEADER_BYTES + 8 * layout.width * (cfg.loop.max_iterations + 8)))

        class Capture:
            def iteration(self, rec: Any) -> None:
                if ring.put(rec) is not True:
                    raise RuntimeError("the bench's run has a row the ring cannot carry")

            def event(self, *_: Any) -> None:
                pass

        run_loop(cfg, drv, Capture())
        with tempfile.TemporaryDirectory() as tmp:  # the viewer's statics, as a recorder makes them
            viz = recorder.McapRecorder(Path(tmp) / "v.mcap", cfg.model_copy(update={"record": cfg.record.model_copy(
                update={"writer": "inline"})}), drv.info)
            viz.close()
    finally:
        drv.close()
    return layout, ring.block(0, ring.count), list(ring.reasons), viz.viz


def _writer_side_us(cfg: RunConfig, path: Path, repeat: int) -> float:
    """The writer process's work per iteration (ring rows to messages, JSON, /tf, foxglove-sdk's
    MCAP writer, zstd, file), on the rows of one recorded run in the blocks one wake-up of the
    process finds, timed alone: it runs on another core than the loop, and must stay below a loop
    iteration to keep up."""
    from spjctl.record import writer
    from spjctl.record.process import POLL_S

    layout, blocks, reasons, viz = _ring_rows(cfg)
    n = sum(len(b) for b in blocks)
    # In blocks as the writer process finds them, one per wake-up (every POLL_S at ~100 us an
    # iteration), not the whole run at once: its block encoder costs less per row on more rows.
    rows = np.concatenate(blocks)
    step = max(1, round(POLL_S / 100e-6))
    blocks = [rows[i : i + step] for i in range(0, n, step)]

    def one() -> float:
        lw = writer._LogWriter(path, cfg.controller.law, {}, viz)
        t0 = time.perf_counter()
        writer.write_ring_rows(lw, layout, blocks, reasons)
        lw.finish()
        return (time.perf_counter() - t0) / n

    return measure_runs(one, max(repeat, 5))["median"] * 1e6


class _InCall:
    """A sink in front of the recorder that times its calls: their sum (what the loop's thread
    spends in recording, preemptions by other processes included) and each iteration() call
    (the median: the recorder's own work per iteration)."""

    def __init__(self, rec: Any) -> None:
        self.rec, self.seconds = rec, 0.0
        self.each: list[float] = []

    def iteration(self, r: Any) -> None:
        t0 = time.perf_counter()
        self.rec.iteration(r)
        dt = time.perf_counter() - t0
        self.seconds += dt
        self.each.append(dt)

    def event(self, t: float, kind: str, data: dict[str, Any]) -> None:
        t0 = time.perf_counter()
        self.rec.event(t, kind, data)
        self.seconds += time.perf_counter() - t0


class _WriterChildren:
    """Two writer processes for the bench: the real one, and one forked while the module's
    ``write_ring_rows`` was replaced by a stub that only counts the rows (so that child frees
    them unencoded): the loop's side of the hand-off (copy, ring, pipe messages, the final
    safety stop's sync) without the other core's encoding competing for the CPU."""

    def __init__(self) -> None:
        from spjctl.record import process

        self._w = process
        self._before = process._PROC  # (this process's own writer child, kept for after the bench)
        process._PROC = None
        self.real = process._writer_process()
        keep = process.write_ring_rows
        process.write_ring_rows = lambda lw, layout, blocks, reasons: sum(len(b) for b in blocks)
        process._PROC = None
        try:
            self.stub = process._writer_process()
        finally:
            process.write_ring_rows = keep
        process._PROC = self.real

    def use(self, stub: bool) -> None:
        self._w._PROC = self.stub if stub else self.real

    def close(self) -> None:
        for p in (self.stub, self.real):
            if p is not None:
                p.kill()
        self._w._PROC = self._before


def _cpu_ns(pid: int) -> int | None:
    """CPU time a process has run, in ns (Linux /proc/PID/schedstat; None elsewhere)."""
    try:
        return int(Path(f"/proc/{pid}/schedstat").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def _paired_recording(cfg: RunConfig, tmp: Path, pairs: int) -> dict[str, Any]:
    """Loop iteration with the recorder (writer process) vs NullSink, interleaved: each recorded
    run between two unrecorded ones, so drifting machine load hits both alike; the cost is the
    median of the differences. Each run is timed on the wall clock and on the loop thread's own
    CPU clock (``time.thread_time``: what the loop's thread itself spends, without the time it
    waits for a core that another process holds); the writer process's CPU time per iteration
    is read from the kernel around each recorded run (loop and close: every row written). The
    same with the stub writer child (the hand-off only), in the same rounds. Then three more
    recorded runs timing the recorder's calls themselves."""
    from spjctl.driver import make_driver
    from spjctl.loop import run_loop
    from spjctl.record import McapRecorder

    n_run = [0]
    iterations: list[int] = []
    medians: list[float] = []
    writer_cpu: list[float] = []
    children = _WriterChildren()

    def one(record: bool, in_call: bool = False, stub: bool = False) -> tuple[float, float, float]:
        """(wall s, loop thread CPU s, s in the recorder's calls) per iteration."""
        n_run[0] += 1
        children.use(stub)
        drv = make_driver(cfg)
        rec = McapRecorder(tmp / f"r{n_run[0]}.mcap", cfg, drv.info) if record else None
        sink = _InCall(rec) if in_call else rec
        pid = rec._proc.pid if rec is not None and rec._proc is not None else None
        w0 = _cpu_ns(pid) if pid is not None else None
        try:
            t0, c0 = time.perf_counter(), time.thread_time()
            res = run_loop(cfg, drv, sink)
            dt, dc = time.perf_counter() - t0, time.thread_time() - c0
        finally:
            if rec is not None:
                rec.close()
            drv.close()
        n = res.metrics.iterations
        iterations.append(n)
        if w0 is not None and not stub:
            w1 = _cpu_ns(pid)  # type: ignore[arg-type]
            if w1 is not None:
                writer_cpu.append((w1 - w0) * 1e-9 / n)
        if isinstance(sink, _InCall):
            medians.append(statistics.median(sink.each))
            return dt / n, dc / n, sink.seconds / n
        return dt / n, dc / n, 0.0

    def diff(x: tuple[float, ...], y: tuple[float, ...], z: tuple[float, ...], i: int) -> float:
        return x[i] - (y[i] + z[i]) / 2

    try:
        one(False), one(True), one(True, stub=True)  # warm: imports, the ring slots
        nulls, nulls_cpu, recs, diffs, cpu_diffs, stub_diffs, stub_cpu = [], [], [], [], [], [], []
        for _ in range(pairs):
            a, b, c = one(False), one(True), one(False)
            d, e = one(True, stub=True), one(False)
            nulls += [(a[0] + c[0]) / 2, (c[0] + e[0]) / 2]
            nulls_cpu += [(a[1] + c[1]) / 2, (c[1] + e[1]) / 2]
            recs.append(b[0])
            diffs.append(diff(b, a, c, 0))
            cpu_diffs.append(diff(b, a, c, 1))
            stub_diffs.append(diff(d, c, e, 0))
            stub_cpu.append(diff(d, c, e, 1))
        in_call = statistics.median(one(True, True)[2] for _ in range(3))
    finally:
        children.close()
    n_med = statistics.median(nulls)
    over = statistics.median(diffs)
    cpu_med = statistics.median(nulls_cpu)
    return {
        "iterations": statistics.median(iterations),
        "pairs": pairs,
        "iteration_null_us": n_med * 1e6,
        "iteration_recording_us": statistics.median(recs) * 1e6,
        "overhead_us": over * 1e6,
        "overhead_fraction": over / n_med,
        "overhead_us_each": [round(d * 1e6, 1) for d in diffs],
        "iteration_null_cpu_us": cpu_med * 1e6,
        "overhead_cpu_us": statistics.median(cpu_diffs) * 1e6,
        "overhead_cpu_fraction": statistics.median(cpu_diffs) / cpu_med,
        "overhead_cpu_us_each": [round(d * 1e6, 1) for d in cpu_diffs],
        "handoff_us": statistics.median(stub_diffs) * 1e6,
        "handoff_fraction": statistics.median(stub_diffs) / n_med,
        "handoff_us_each": [round(d * 1e6, 1) for d in stub_diffs],
        "handoff_cpu_us": statistics.median(stub_cpu) * 1e6,
        "in_call_us": in_call * 1e6,
        "in_call_median_us": statistics.median(medians) * 1e6,
        "writer_cpu_us": statistics.median(writer_cpu) * 1e6 if writer_cpu else None,
    }


def bench_recording(repeat: int) -> dict[str, Any]:
    """Recording cost per loop iteration, McapRecorder (writer process) vs NullSink, paired: the
    180 deg case held for RECORDING_HELD_ITERATIONS (the headline) and the plain 180 deg episode
    (176 iterations: the final safety stop's sync weighs more); the writer process's work."""
    from spjctl.record import McapRecorder

    held = _episode_cfg([f"loop.max_iterations={RECORDING_HELD_ITERATIONS}", "loop.threshold=1e-300"])
    cfg = _episode_cfg()
    with tempfile.TemporaryDirectory() as tmp:
        from spjctl.driver import make_driver

        info = make_driver(cfg)
        drv_info = info.info
        info.close()
        tmpd = Path(tmp)
        out = _paired_recording(held, tmpd, max(repeat, 9))
        out["episode"] = _paired_recording(cfg, tmpd, max(repeat, 15))
        path = tmpd / "bench.mcap"

        def open_close() -> float:
            t0 = time.perf_counter()
            McapRecorder(path, cfg, drv_info, overwrite=True).close()
            return time.perf_counter() - t0

        oc = measure_runs(open_close, repeat)
        out["writer_process_us"] = _writer_side_us(held, tmpd / "writer.mcap", repeat)
        out["log_bytes_held"] = max((p.stat().st_size for p in tmpd.glob("r*.mcap")), default=0)
    out["open_close_ms"] = oc["median"] * 1e3
    out["repeats"] = repeat
    return out


def bench_replay(repeat: int) -> dict[str, Any]:
    """Open-loop replay (spjctl.replay.replay) of a recorded 180 deg run: iterations per second."""
    from spjctl.episode import run_episode
    from spjctl.replay import replay

    cfg = _episode_cfg(["record.enabled=true"])
    with tempfile.TemporaryDirectory() as tmp:
        _, path = run_episode(cfg, Path(tmp) / "replay.mcap")
        assert path is not None
        steps = 0

        def one() -> float:
            nonlocal steps
            t0 = time.perf_counter()
            rep = replay(path)
            dt = time.perf_counter() - t0
            steps = rep.steps
            assert rep.ok, "replay mismatch"
            return rep.steps / dt

        stats = measure_runs(one, repeat)
    return {"iterations_per_s": stats["median"], "min": stats["min"], "steps": steps, "repeats": repeat}


def bench_batch(episodes: int, workers: int | None) -> dict[str, Any]:
    """Episodes per second through the engine's process executor (one episode per task, no recording)."""
    from spjctl.config import config_to_dict
    from spjctl.experiments.executors.process import default_workers, run_items

    workers = workers or default_workers()
    rolls = np.linspace(90.0, 180.0, episodes)
    items = [
        {"index": i, "config": config_to_dict(_episode_cfg([f"scenario.roll_deg={r:.6g}"]))}
        for i, r in enumerate(rolls)
    ]
    t0 = time.perf_counter()
    n = ok = 0
    for res in run_items(items, workers):
        n += 1
        ok += res.get("reason") == "converged"
    dt = time.perf_counter() - t0
    return {"episodes": n, "converged": ok, "workers": workers, "seconds": dt, "episodes_per_s": n / dt}


def _exact_lstsq(J: np.ndarray, e: np.ndarray) -> np.ndarray:
    """u = (J^T J)^-1 J^T e in exact rational arithmetic (full-rank J): the oracle for accuracy."""
    from fractions import Fraction

    A = [[Fraction(v) for v in row] for row in J.tolist()]
    b = [Fraction(v) for v in e.tolist()]
    n = J.shape[1]
    M = [[sum(A[k][i] * A[k][j] for k in range(len(A))) for j in range(n)] for i in range(n)]
    r = [sum(A[k][i] * b[k] for k in range(len(A))) for i in range(n)]
    for c in range(n):  # Gauss-Jordan, exact
        p = next(i for i in range(c, n) if M[i][c] != 0)
        M[c], M[p], r[c], r[p] = M[p], M[c], r[p], r[c]
        inv = 1 / M[c][c]
        M[c] = [v * inv for v in M[c]]
        r[c] *= inv
        for i in range(n):
            if i != c and M[i][c] != 0:
                f = M[i][c]
                M[i] = [a - f * b_ for a, b_ in zip(M[i], M[c], strict=True)]
                r[i] -= f * r[c]
    return np.array([float(v) for v in r])


def bench_pinv(repeat: int) -> list[dict[str, Any]]:
    """Accuracy and cost of pseudo-inverse choices on ESM task Jacobians J_sm (8x6) near 180 deg.

    Error: max over the states of |u - u_exact| / |u_exact|, u = J^+ e, u_exact in exact
    rational arithmetic; "vs reference" is the same against laws.pinv_solve's bits.
    """
    from spjctl import fastpath, laws
    from spjctl.driver import make_driver
    from spjctl.target import Target

    states = []
    for roll in (140.0, 175.0, 179.0, 179.9):
        cfg = _config("viper850-sim", [f"scenario.roll_deg={roll}"])
        drv = make_driver(cfg)
        try:
            obs = drv.read()
            eJe = drv.eJe(obs.q)
            t = Target(cfg)
            from spjctl.geometry import inv_h, twist_transform

            cVe = twist_transform(inv_h(drv.info.eMc))
        finally:
            drv.close()
        L = laws.interaction_matrix(obs.s, obs.Z)
        Ls = laws.interaction_matrix(t.s_star, t.Z_star)
        J = laws.mean_jacobian(L, Ls, cVe, eJe)
        e = laws.feature_error(obs.s, t.s_star)
        states.append((roll, J, e, _exact_lstsq(J, e)))

    def eigh_u(J: np.ndarray, e: np.ndarray) -> np.ndarray:
        w, V = np.linalg.eigh(J.T @ J)
        keep = w > (laws.PINV_RCOND**2) * w[-1]
        return (V[:, keep] / w[keep]) @ (V[:, keep].T @ (J.T @ e))

    def qr_u(J: np.ndarray, e: np.ndarray) -> np.ndarray:
        Q, R = np.linalg.qr(J)
        return np.linalg.solve(R, Q.T @ e)

    def svd_reordered(J: np.ndarray, e: np.ndarray) -> np.ndarray:
        U, sv, Vt = np.linalg.svd(J, full_matrices=False)
        return Vt.T @ ((U.T @ e) / sv)

    methods: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {
        "laws.pinv_solve (SVD gesdd, ((eᵀU)/σ)Vᵀ) = reference": lambda J, e: laws.pinv_solve(J, e)[0],
        "fastpath.pinv_solve (same gufunc, no wrapper)": lambda J, e: fastpath.pinv_solve(J, e)[0],
        "laws.pinv matrix (V/σ)Uᵀ, then ·e": lambda J, e: laws.pinv(J).J_pinv @ e,
        "SVD, reordered V((Uᵀe)/σ)": svd_reordered,
        "lstsq (gelsd, rcond 1e-6)": lambda J, e: np.linalg.lstsq(J, e, rcond=laws.PINV_RCOND)[0],
        "QR (Householder) + triangular solve": qr_u,
        "normal equations solve(JᵀJ, Jᵀe)": lambda J, e: np.linalg.solve(J.T @ J, J.T @ e),
        "eigh(JᵀJ), drop λ < 1e-12 λmax": eigh_u,
    }
    rows = []
    for name, fn in methods.items():
        err = ref_err = 0.0
        for _, J, e, exact in states:
            u = fn(J, e)
            ref = laws.pinv_solve(J, e)[0]
            err = max(err, float(np.linalg.norm(u - exact) / np.linalg.norm(exact)))
            ref_err = max(ref_err, float(np.linalg.norm(u - ref) / np.linalg.norm(ref)))
        J, e = states[1][1], states[1][2]
        rows.append(
            {
                "method": name,
                "max_rel_error_vs_exact": err,
                "max_rel_diff_vs_reference": ref_err,
                "us": measure(lambda fn=fn, J=J, e=e: fn(J, e), max(3, repeat // 2), 0.03)["median"] * 1e6,
            }
        )
    conds = [float(np.linalg.cond(J)) for _, J, _, _ in states]
    return [{"states": [s[0] for s in states], "cond": conds}, *rows]


# -- driver ------------------------------------------------------------------------------------


def _bench_engine(repeat: int) -> list[dict[str, Any]]:
    from spjctl.experiments.bench_engine import bench_engine

    return bench_engine(repeat)


def run_bench(
    sections: list[str] | None = None,
    repeat: int = 7,
    batch_episodes: int = 16,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
    against: str | None = None,
) -> dict[str, Any]:
    """Run the chosen sections; returns the JSON-able result.

    ``against``: a git revision the loop section is paired with (before/after, :func:`paired_loop`).
    """
    sections = list(sections or SECTIONS)
    unknown = [s for s in sections if s not in SECTIONS]
    if unknown:
        raise ValueError(f"unknown bench section(s) {', '.join(unknown)}; known: {', '.join(SECTIONS)}")
    if against is not None:
        if "loop" not in sections:
            raise BenchInputError("--against pairs the loop section: use it with --only loop (or all sections)")
        revision_tree(against)  # a bad revision fails here, before any section runs
    result: dict[str, Any] = {"machine": machine_info(), "visp_step_us": VISP_STEP_US, "targets": TARGETS}
    result["settings"] = {"repeat": repeat, "sections": sections, "batch_episodes": batch_episodes,
                          "against": against}
    runners: dict[str, Callable[[], Any]] = {
        "steps": lambda: bench_steps(repeat),
        "pinv": lambda: bench_pinv(repeat),
        "loop": lambda: bench_loop(repeat, against),
        "rendered": lambda: bench_rendered(repeat),
        "episode": lambda: bench_episode(repeat),
        "recording": lambda: bench_recording(repeat),
        "live": lambda: _bench_live(repeat),
        "replay": lambda: bench_replay(max(3, repeat // 2)),
        "batch": lambda: bench_batch(batch_episodes, workers),
        "engine": lambda: _bench_engine(max(3, repeat // 2)),
    }
    t0 = time.perf_counter()
    for s in sections:
        if progress:
            progress(s)
        result[s] = runners[s]()
    result["seconds"] = time.perf_counter() - t0
    if hasattr(os, "getloadavg"):
        result["machine"]["load_average_end"] = list(os.getloadavg())
    return result


def _bench_live(repeat: int) -> dict[str, Any]:
    from spjctl.bench_live import ITERATIONS, bench_live

    return bench_live(repeat, _episode_cfg([f"loop.max_iterations={ITERATIONS}", "loop.threshold=1e-300"]))


def _fmt(v: float | None, spec: str = ".3g") -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def _mark(ok: bool) -> str:
    return "[green]✓[/]" if ok else "[red]✗[/]"


def render(result: dict[str, Any]) -> list[Any]:
    """Rich renderables of a bench result."""
    from rich.table import Table

    out: list[Any] = []
    m = result["machine"]
    out.append(
        f"[bold]spjctl bench[/] · {m['cpu']} · {m['cores']} cores · Python {m['python']} · "
        f"numpy {m['versions'].get('numpy')} · load {', '.join(f'{x:.2f}' for x in m.get('load_average_start', []))}"
        f" · median of {result['settings']['repeat']} repeats"
    )
    if "steps" in result:
        for robot, _ in ROBOTS:
            rows = [r for r in result["steps"] if r["robot"] == robot]
            skipped = [r for r in rows if "skipped" in r]
            if skipped:
                out.append(f"[yellow]{robot}: skipped ({skipped[0]['skipped']})[/]")
                continue
            if not rows:
                continue
            t = Table(title=f"{robot} ({rows[0]['n_joints']} joints): one control step, 4 points "
                      f"(µs, median; ViSP C++ {VISP_STEP_US} µs)")
            for c in ("law", "mode", "reference", "fast", "speed-up", "× ViSP", "max |Δq̇|", "target"):
                t.add_column(c, justify="left" if c in ("law", "mode") else "right")
            for r in rows:
                tgt = ""
                if robot == "viper850" and r["law"] == "spj (RFM)":
                    tgt = f"≤ {TARGETS['spj_rfm_step_us']:g} {_mark(r['fast_us'] <= TARGETS['spj_rfm_step_us'])}"
                elif robot == "viper850" and r["law"] in ("esm", "spjasm (full)"):
                    tgt = f"≤ {TARGETS['full_step_us']:g} {_mark(r['fast_us'] <= TARGETS['full_step_us'])}"
                t.add_row(
                    r["law"],
                    r["mode"],
                    f"{r['reference_us']:.1f}",
                    f"{r['fast_us']:.1f}",
                    f"{r['speedup']:.1f}×",
                    f"{r['ratio_to_visp']:.2f}",
                    f"{r['max_abs_diff']:.0e}",
                    tgt,
                )
            out.append(t)
    if "pinv" in result:
        head, *rows = result["pinv"]
        conds = ", ".join(f"{r:g}°: {c:.2g}" for r, c in zip(head["states"], head["cond"], strict=True))
        pt = Table(title=f"pseudo-inverse of J_sm (8×6), u = J⁺e; cond {conds}")
        for c in ("method", "rel. error vs exact", "rel. diff vs reference", "µs"):
            pt.add_column(c, justify="left" if c == "method" else "right")
        for r in rows:
            pt.add_row(r["method"], f"{r['max_rel_error_vs_exact']:.1e}", f"{r['max_rel_diff_vs_reference']:.1e}",
                       f"{r['us']:.1f}")
        out.append(pt)
    t = Table(title="loop, episode, recording, replay, batch (median)")
    t.add_column("measure")
    t.add_column("value", justify="right")
    t.add_column("target", justify="right")
    if "loop" in result:
        lp = result["loop"]
        goal = TARGETS["loop_iteration_us"]
        for key, what in (("iteration", "nothing recorded"), ("iteration_recording", "recording on")):
            now = lp[f"{key}_us"]
            value = f"{now:.0f} µs ({lp['iterations_per_episode']} it)"
            if f"{key}_before_us" in lp:
                value = (f"{now:.0f} µs vs {lp[f'{key}_before_us']:.0f} µs at {lp['against']} "
                         f"(× {lp[f'{key}_ratio']:.2f})")
            t.add_row(f"loop iteration, analytic camera, {what} (180° run / iterations)", value,
                      f"≤ {goal:g} µs {_mark(now <= goal)}")
            if f"{key}_cpu_us" in lp:
                t.add_row(f"  loop thread's CPU time per iteration, {what}",
                          f"{lp[f'{key}_cpu_us']:.0f} µs vs {lp[f'{key}_cpu_before_us']:.0f} µs "
                          f"(× {lp[f'{key}_cpu_ratio']:.2f})", "")
        if "same_numbers" in lp:
            def word(same: bool | None) -> str:
                return "-" if same is None else "[green]bit-identical[/]" if same else "[yellow]differ[/]"

            its = f"({lp['iterations_per_episode']} vs {lp['iterations_per_episode_before']} it)"
            t.add_row(f"  q and q̇ of every iteration vs {lp['against']}", f"{word(lp.get('same_commands'))} {its}", "")
            t.add_row(f"  q, s, Z, cMo, eJe, q̇ of every iteration vs {lp['against']}", word(lp["same_numbers"]), "")
    if "rendered" in result:
        rd = result["rendered"]
        if "skipped" in rd:
            t.add_row("loop iteration, rendered camera", f"[yellow]skipped: {rd['skipped']}[/]", "")
        else:
            for res in ("640x480", "320x240"):
                v = rd[res]["iterations_per_s"]
                tgt = f"≥ 20 {_mark(v >= 20)}" if res == "640x480" else ""
                t.add_row(f"loop rate, rendered camera {res}", f"{v:.1f} it/s ({1e3 / v:.1f} ms/it)", tgt)
    if "episode" in result:
        ep = result["episode"]
        ok = ep["episode_ms"] <= TARGETS["episode_ms"]
        t.add_row("180° Viper850 episode (driver + loop, no log)", f"{ep['episode_ms']:.1f} ms",
                  f"≤ 50 ms {_mark(ok)}")
        t.add_row("  of which run_loop", f"{ep['loop_only_ms']:.1f} ms", "")
    if "recording" in result:
        rc = result["recording"]
        held = f"180° held {rc['iterations']:.0f} it"
        if "overhead_cpu_us" in rc:
            ok = rc["overhead_cpu_fraction"] < TARGETS["recording_fraction"]
            t.add_row(
                f"recording cost per iteration, loop thread's CPU, paired (recorded vs NullSink, {held})",
                f"{rc['overhead_cpu_us']:.1f} µs = {100 * rc['overhead_cpu_fraction']:.1f} % of "
                f"{rc['iteration_null_cpu_us']:.0f} µs",
                f"< 10 % {_mark(ok)}",
            )
        ok = rc["overhead_fraction"] < TARGETS["recording_fraction"]
        t.add_row(
            f"recording cost per iteration, wall clock, paired ({held}; the writer's CPU competes at load)",
            f"{rc['overhead_us']:.1f} µs = {100 * rc['overhead_fraction']:.1f} % of {rc['iteration_null_us']:.0f} µs",
            f"< 10 % {_mark(ok)}",
        )
        if "handoff_us" in rc:
            t.add_row("  the hand-off only, paired (writer child frees the rows unencoded): wall / CPU",
                      f"{rc['handoff_us']:.1f} / {rc.get('handoff_cpu_us', float('nan')):.1f} µs", "")
        if "in_call_median_us" in rc:
            t.add_row("  inside the recorder's calls (loop thread): all / median iteration() call",
                      f"{rc['in_call_us']:.1f} / {rc['in_call_median_us']:.1f} µs", "")
        if "episode" in rc:
            ep = rc["episode"]
            t.add_row(
                f"  the 180° episode ({ep['iterations']:.0f} it): CPU / wall / hand-off wall",
                f"{ep.get('overhead_cpu_us', float('nan')):.1f} / {ep['overhead_us']:.1f} / "
                f"{ep.get('handoff_us', float('nan')):.1f} µs",
                "",
            )
        t.add_row("  recorder open + finalize", f"{rc['open_close_ms']:.1f} ms", "")
        if "writer_process_us" in rc:
            w_us, it_us = rc["writer_process_us"], rc["iteration_null_us"]
            in_run = rc.get("writer_cpu_us")
            t.add_row("  writer process per iteration (foxglove-sdk MCAP writer): alone / CPU in the runs",
                      f"{w_us:.0f} / {'-' if in_run is None else f'{in_run:.0f}'} µs",
                      f"< {it_us:.0f} µs, keeps up {_mark(w_us < it_us)}")
    if "live" in result:  # spjctl.bench_live: --live, a subscribed WebSocket client vs none
        lv = result["live"]
        t.add_row(
            "live: iteration with a WebSocket client vs none",
            f"{lv['iteration_client_us']:.0f} vs {lv['iteration_no_client_us']:.0f} µs "
            f"(Δ {lv['client_cost_us']:+.0f} µs = {100 * lv['client_cost_fraction']:+.1f} %)",
            f"{lv['client_messages']} messages received",
        )
    if "replay" in result:
        rp = result["replay"]
        t.add_row("replay (incl. reading the log)", f"{rp['iterations_per_s']:.0f} it/s", "")
    if "batch" in result:
        b = result["batch"]
        t.add_row(
            f"batch (run_items, {b['workers']} workers, {b['episodes']} episodes)",
            f"{b['episodes_per_s']:.1f} episodes/s",
            "",
        )
    if t.row_count:
        out.append(t)
    if "loop" in result:
        bd = result["loop"]["breakdown_us"]
        bt = Table(title="where one loop iteration goes (µs per call, median, 180° start state)")
        bt.add_column("call")
        bt.add_column("µs", justify="right")
        for k, v in bd.items():
            bt.add_row(k, f"{v:.1f}")
        # One of each call an iteration makes (RFM step; write is inside send; eJe a look-up).
        skip = ("reference", "full law", "driver.write")
        parts = sum(v for k, v in bd.items() if not any(x in k for x in skip))
        bt.add_row("[dim]sum of the parts (roll-first step, the full law's extra, once-per-episode costs)[/]",
                   f"[dim]{parts:.0f}[/]")
        bt.add_row("[dim]measured iteration[/]", f"[dim]{result['loop']['iteration_us']:.0f}[/]")
        out.append(bt)
    if "engine" in result:
        from spjctl.experiments.bench_engine import render_engine

        out.append(render_engine(result["engine"]))
    return out
