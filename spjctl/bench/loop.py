"""``spjctl bench --only loop,rendered,episode``: one loop iteration (analytic camera, with and
without recording; paired with another revision's code by :func:`paired_loop`), where it goes
(:func:`loop_breakdown`), the rendered camera's loop rate, the whole 180 deg episode."""

from __future__ import annotations

import importlib
import itertools
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from spjctl.bench.common import (
    BenchInputError,
    _config,
    _episode_cfg,
    _repo_root,
    _timed_loop,
    measure,
    measure_runs,
    revision_tree,
)
from spjctl.config import RunConfig


def loop_breakdown(repeat: int) -> dict[str, float]:
    """Microseconds of each call one loop iteration makes, at the 180 deg start state."""
    from spjctl.controller import SIGMA_FULL
    from spjctl.driver import make_driver
    from spjctl.laws import saturate_floats, saturation_limits
    from spjctl.loop import _finite, _first_outside, build_controller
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
        cmd_l, sat_l = out.qdot.tolist(), saturation_limits(qmax)
        _, q_next = guard.limit_ahead(out.qdot, obs)

        def limit_check() -> object:  # the loop's own joint-limit look-ahead, on limit_ahead's q + q_dot dt
            return _first_outside(q_next, lo, hi)

        parts: dict[str, Callable[[], object]] = {
            "driver.read (float64 pose and eJe + camera + solvePnP)": drv.read,
            "driver.eJe (of the q just read)": lambda: drv.eJe(q),
            "controller.step (fast path)": lambda: fast.step(obs.s, obs.Z, obs.cMo, eJe),
            "controller.step (fast path, full law σ = 1)": lambda: full.step(obs.s, obs.Z, obs.cMo, eJe),
            "controller.step (reference)": lambda: ref.step(obs.s, obs.Z, obs.cMo, eJe),
            "metrics.observe_pose": lambda: acc.observe_pose(obs.cMo_true),
            "metrics.step_floats (the loop's lists)": lambda: acc.step_floats(
                out.sigma, out.err_norm, out.cond, cmd_l, out.qdot, cmd_l, False),
            "loop._finite(s, Z, cMo) (q: check_feedback's)": lambda: _finite(obs.s, obs.Z, obs.cMo),
            "laws.saturate_floats (the limits checked at the start)": lambda: saturate_floats(out.qdot, cmd_l, sat_l),
            "safety.limit_ahead (Supervisor)": lambda: guard.limit_ahead(out.qdot, obs),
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


def _iteration_median(cfg: RunConfig, sink_factory: Callable[[], Any] | None = None) -> float:
    """Seconds of one iteration, the median over an episode's iterations: the time between the
    ends of consecutive iterations (run_loop's on_iteration), so the episode's set-up and end
    are not in it."""
    from spjctl.driver import make_driver
    from spjctl.loop import run_loop

    stamps: list[float] = []
    mark, pc = stamps.append, time.perf_counter
    drv = make_driver(cfg)
    sink = sink_factory() if sink_factory else None
    try:
        run_loop(cfg, drv, sink, lambda k, e: mark(pc()))
    finally:
        if sink is not None:
            sink.close()
        drv.close()
    return statistics.median(b - a for a, b in itertools.pairwise(stamps))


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
        from spjctl.record import McapRecorder

        each = measure_runs(lambda: _iteration_median(cfg), repeat)
        each_rec = measure_runs(lambda: _iteration_median(cfg, lambda: McapRecorder(path, cfg, info)), repeat)
    return {
        "iteration_each_us": each["median"] * 1e6,
        "iteration_recording_each_us": each_rec["median"] * 1e6,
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
import gc, hashlib, json, os, statistics, sys, tempfile, time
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
        stamps = []  # the end of each iteration (run_loop's on_iteration, as spjctl run's progress bar)
        mark = stamps.append
        pc = time.perf_counter
        gc.collect()
        t0 = time.perf_counter()
        c0 = time.thread_time()
        res = run_loop(cfg, drv, sink, lambda k, e: mark(pc()))
        c1 = time.thread_time()
        t1 = time.perf_counter()
    finally:
        if sink is not None and hasattr(sink, "close"):
            sink.close()
        drv.close()
    n = res.metrics.iterations
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    out = {"s_per_it": (t1 - t0) / n, "cpu_per_it": (c1 - c0) / n, "iterations": n, "reason": res.reason,
           "it_median": statistics.median(gaps) if gaps else None}
    if kind == "fp":
        out["fingerprint"] = sink.h.hexdigest()
        out["fingerprint_commands"] = sink.c.hexdigest()
    return out


try:
    from spjctl import native
except ImportError:
    native = None
# (An editable install's finder serves a module the tree lacks from the installed tree: not this tree's.)
if native is None or os.path.dirname(native.__file__) != os.path.dirname(spjctl.__file__):
    truth = "Python (a tree before the compiled twin)"
else:
    truth = native.status()
print(json.dumps({"ready": True, "spjctl": spjctl.__file__, "drivers": drivers.__file__, "sim_truth": truth}),
      flush=True)
for line in sys.stdin:
    cmd = line.strip()
    if cmd == "quit":
        break
    try:
        print(json.dumps(episode(cmd)), flush=True)
    except Exception as exc:
        print(json.dumps({"error": f"{type(exc).__name__}: {exc}"}), flush=True)
"""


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
        self.sim_truth = str(hello.get("sim_truth", "unknown"))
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
            k: {"null": [], "rec": [], "null_cpu": [], "rec_cpu": [], "null_it": [], "rec_it": []} for k in sides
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
                    if got.get("it_median") is not None:
                        vals[side][kind + "_it"].append(got["it_median"])
    finally:
        for w in workers.values():
            w.close()
    out: dict[str, Any] = {"against": rev, "against_commit": sha, "repeats": repeat}
    # The loop thread's own CPU time (time.thread_time) beside the wall clock: what the loop costs
    # without the time other processes on the shared cores take from it (the writer process's
    # CPU, on the other core, is not in it).
    for kind, key in (("null", "iteration"), ("rec", "iteration_recording"),
                      ("null_cpu", "iteration_cpu"), ("rec_cpu", "iteration_recording_cpu"),
                      ("null_it", "iteration_each"), ("rec_it", "iteration_recording_each")):
        a, b = vals["after"][kind], vals["before"][kind]
        if len(a) != repeat or len(b) != repeat:  # not measured on one side (an older worker)
            continue
        out[f"{key}_us"] = statistics.median(a) * 1e6
        out[f"{key}_min_us"] = min(a) * 1e6
        out[f"{key}_before_us"] = statistics.median(b) * 1e6
        out[f"{key}_before_min_us"] = min(b) * 1e6
        out[f"{key}_ratio"] = statistics.median(x / y for x, y in zip(a, b, strict=True))
    out["sim_truth"], out["sim_truth_before"] = workers["after"].sim_truth, workers["before"].sim_truth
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
