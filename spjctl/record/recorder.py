"""The recorder: a :class:`spjctl.sink.Sink` that writes one run to an MCAP file.

The writer flushes (closes its open chunk) at least every ``record.flush_period_s`` of wall
time, so a ``kill -9`` loses at most that much; ``close()`` finalizes the file on every other
exit.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from spjctl.config import RunConfig, config_to_dict
from spjctl.driver import DriverInfo
from spjctl.record.schemas import SCHEMA_VERSION, T_EVENT, T_IMAGE, _dumps, _ns, clean, versions
from spjctl.record.writer import _all_finite, _flat, _image_payload, _LogWriter, _pack, _unpack, _writer_process
from spjctl.sink import IterationRecord


class McapRecorder:
    """Sink that writes one run to an MCAP file; a context manager that always finalizes.

    With ``record.writer = "process"`` (where a child can be forked) the loop's process only
    queues the records and, at each drain, packs their numbers into one buffer sent to the
    writer process, which encodes, compresses and writes them; ``close()`` returns when the
    file is final. ``"inline"`` does all of it here. Both write the same bytes.
    """

    CLOSE_TIMEOUT_S = 60.0

    def __init__(self, path: str | Path, cfg: RunConfig, info: DriverInfo) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.law = cfg.controller.law
        self.flush_period = cfg.record.flush_period_s
        self.image_every = cfg.record.image_every
        meta = {
            "spjctl": {
                "schema_version": str(SCHEMA_VERSION),
                "config": orjson.dumps(config_to_dict(cfg)).decode(),
                "seed": str(cfg.seed),
                "driver": cfg.driver,
                "versions": orjson.dumps(versions()).decode(),
            },
            "driver_info": {
                "name": info.name,
                "n_joints": str(info.n_joints),
                "eMc": _dumps(_flat(info.eMc)).decode(),
                "q_min": _dumps(info.q_min).decode(),
                "q_max": _dumps(info.q_max).decode(),
                "qdot_max": _dumps(info.qdot_max).decode(),
                "roll_joint": str(info.roll_joint),
            },
        }
        if info.s_star is not None:  # a taught s* (drivers.inject): replay needs it
            meta["driver_info"]["s_star"] = _dumps(_flat(info.s_star)).decode()
        if info.injected is not None:  # the errors of a simulation study, as drawn
            meta["driver_info"]["injected"] = orjson.dumps(info.injected).decode()
        self._proc = _writer_process() if getattr(cfg.record, "writer", "inline") == "process" else None
        self._lw: _LogWriter | None = None
        if self._proc is None:
            self._lw = _LogWriter(self.path, self.law, meta)
        else:
            # Created (or refused: permissions, ...) here, so errors reach the caller at once.
            open(self.path, "wb").close()
            with self._proc.lock:
                self._rid = self._proc.next_id
                self._proc.next_id += 1
            self._proc.send(("o", self._rid, str(self.path), self.law, meta))
        self._last_flush = time.monotonic()
        self._t = 0.0
        self._closed = False
        self._target_M: np.ndarray | None = None
        self._pending: list[IterationRecord] = []

    @property
    def writer(self) -> str:
        """"process" or "inline": where the file is written."""
        return "inline" if self._proc is None else "process"

    # -- Sink -------------------------------------------------------------
    def iteration(self, rec: IterationRecord) -> None:
        """Queue one iteration; it is encoded and written at the next drain.

        Encoding in bulk, at most every ``record.flush_period_s`` (or 256
        iterations), costs less than half of encoding each iteration between
        the simulator's and the solver's calls (measured: the per-iteration
        path cost ~50 us inside the loop against ~18 us in isolation). The
        records hold the loop's own arrays, which the loop never mutates.
        """
        self._t = rec.obs.t
        self._pending.append(rec)
        if rec.obs.image is not None:
            self._drain()  # frames are large: do not hold them
        if len(self._pending) >= 256 or time.monotonic() - self._last_flush >= self.flush_period:
            self._drain(("f",))
            self._last_flush = time.monotonic()

    def _row(self, rec: IterationRecord) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
        """The numbers of one record, and what only this side can decide: whether the
        target's transform goes out (the target does not move: once, and again if it ever
        changes; Foxglove keeps the latest transform of each frame) and the frame's JPEG."""
        obs, out = rec.obs, rec.out
        fMc, fMo = obs.fMc_true, None
        if fMc is not None and obs.fMo_true is not None and obs.fMo_true is not self._target_M:
            fMo = self._target_M = obs.fMo_true
        image = None
        if obs.image is not None and self.image_every and rec.k % self.image_every == 0:
            image = _image_payload(obs.t, obs.image, obs.corners_px)
        if out is None:
            head = (rec.k, obs.t, obs.valid, obs.reason, None, image)
            qdot = None
        else:
            o = (out.sigma, out.mode, out.lam, out.delta, out.err_norm, out.err_inf, out.cond, out.rank,
                 out.tie_break)
            head = (rec.k, obs.t, obs.valid, obs.reason, o, image)
            qdot = out.qdot
        return head, (obs.q, obs.s, obs.Z, obs.cMo, rec.eJe, obs.cMo_true, qdot, rec.applied, fMc, fMo)

    def _drain(self, *tail: tuple[Any, ...]) -> None:
        """Write (or send) the queued iterations, then the ``tail`` operations, in order."""
        pending, self._pending = self._pending, []
        rows = [self._row(rec) for rec in pending]
        if self._lw is not None:
            # The writer process's own path (pack, one finiteness check, unpack): same bytes.
            heads, sizes, blob = _pack(rows)
            finite = _all_finite(sizes, blob)
            for head, arrays in _unpack(heads, sizes, blob):
                self._lw.row(head, arrays, finite)
            for op in tail:
                self._lw.apply(op)
        elif rows or tail:
            assert self._proc is not None
            heads, sizes, blob = _pack(rows)
            try:
                self._proc.send(("b", self._rid, heads, sizes, blob, tail))
            except OSError as exc:
                raise OSError(f"{self.path}: the log writer process is gone ({exc})") from None

    def image(self, t: float, gray: np.ndarray, corners_px: np.ndarray | None = None) -> None:
        msg = _image_payload(t, gray, corners_px)
        if msg is not None:
            self._drain(("m", T_IMAGE, *msg))

    def event(self, t: float, kind: str, data: dict[str, Any]) -> None:
        t = t if math.isfinite(t) else self._t
        op = ("m", T_EVENT, _ns(t), _dumps(clean({"t": t, "kind": kind, "data": data})))
        if kind == "safety_stop":  # the arm was stopped: make the reason durable at once
            self._drain(op, ("f",))
            self._last_flush = time.monotonic()
        else:
            self._drain(op)  # queued iterations first: the file stays in time order

    # -- lifetime ---------------------------------------------------------
    def close(self) -> None:
        """Finalize the file; when this returns it is complete (both writers)."""
        if self._closed:
            return
        self._closed = True
        if self._lw is not None:
            try:
                self._drain()
            finally:
                self._lw.finish()
            return
        proc = self._proc
        assert proc is not None
        with proc.lock:  # one close at a time: the answers come back in order
            try:
                self._drain(("c",))
                err = proc.wait_ack(self.CLOSE_TIMEOUT_S)
            except (OSError, EOFError, TimeoutError) as exc:
                proc.kill()
                raise OSError(f"{self.path}: the log writer process failed: {exc}") from None
        if err is not None:
            raise OSError(f"{self.path}: writing the log failed: {err}")

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


