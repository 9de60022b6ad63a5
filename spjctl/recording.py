"""MCAP recording and tolerant reading of run logs (an edge of the system).

Writing: :class:`McapRecorder` is a :class:`spjctl.sink.Sink`. Messages are
JSON (orjson: float64 values round-trip exactly) with a ``jsonschema`` per
topic, times in integer ns of the driver's clock. Topics are documented in
``docs/LOG_FORMAT.md``. The writer flushes (closes its open chunk) at least
every ``record.flush_period_s`` of wall time, so a ``kill -9`` loses at most
that much; ``close()`` finalizes the file on every other exit.

Reading: :func:`read_log` walks the file record by record, decompresses each
chunk on its own and keeps going past a damaged chunk, so a truncated file, a
file without a summary or one with a flipped byte still yields every complete
chunk. Problems are collected as one-line strings.
"""

from __future__ import annotations

import base64
import contextlib
import gc
import math
import os
import pickle
import platform
import signal
import threading
import time
import traceback
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.records import Channel, Chunk, Footer, Message, Metadata
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from spjctl import __version__
from spjctl.config import RunConfig, config_to_dict
from spjctl.driver import DriverInfo
from spjctl.geometry import quaternion_from_matrix
from spjctl.mcap_writer import LeanMcapWriter
from spjctl.sink import IterationRecord

SCHEMA_VERSION = 1
MAGIC = b"\x89MCAP0\r\n"

T_OBS, T_CTRL, T_CMD, T_EVENT, T_TF, T_IMAGE = (
    "/spjctl/observation",
    "/spjctl/controller",
    "/spjctl/command",
    "/spjctl/events",
    "/tf",
    "/camera/image",
)

_num_array = {"type": "array", "items": {"type": ["number", "null"]}}
_time = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}

SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    T_OBS: (
        "spjctl.Observation",
        {
            "type": "object",
            "properties": {
                "k": {"type": "integer"},
                "t": {"type": "number"},
                "q": _num_array,
                "s": {**_num_array, "description": "normalized (x, y) per point, flattened"},
                "Z": _num_array,
                "cMo": {"type": ["array", "null"], "description": "pose estimate, 4x4 row-major"},
                "valid": {"type": "boolean"},
                "reason": {"type": "string"},
                "eJe": {"type": ["array", "null"], "description": "6 x n row-major"},
                "cMo_true": {"type": ["array", "null"]},
            },
        },
    ),
    T_CTRL: (
        "spjctl.ControllerState",
        {
            "type": "object",
            "properties": {
                "k": {"type": "integer"},
                "t": {"type": "number"},
                "law": {"type": "string"},
                "sigma": {"type": "integer", "description": "1 full law, 2 roll-first mode, 0 no switching"},
                "mode": {"type": "string"},
                "lam": {"type": ["number", "null"]},
                "delta_deg": {"type": ["number", "null"]},
                "err_norm": {"type": ["number", "null"]},
                "err_inf": {"type": ["number", "null"]},
                "cond": {"type": ["number", "null"]},
                "rank": {"type": "integer"},
                "tie_break": {"type": "boolean"},
                "held": {"type": "boolean"},
            },
        },
    ),
    T_CMD: (
        "spjctl.Command",
        {
            "type": "object",
            "properties": {
                "k": {"type": "integer"},
                "t": {"type": "number"},
                "qdot_cmd": _num_array,
                "qdot_applied": _num_array,
            },
        },
    ),
    T_EVENT: (
        "spjctl.Event",
        {
            "type": "object",
            "properties": {
                "t": {"type": ["number", "null"]},
                "kind": {"type": "string", "description": "mode_switch | safety_stop | end | ..."},
                "data": {"type": "object"},
            },
        },
    ),
    T_TF: (
        "foxglove.FrameTransforms",
        {
            "type": "object",
            "properties": {
                "transforms": {
                    "type": "array",
                    "items": {
                        "type": "object",
                        "properties": {
                            "timestamp": _time,
                            "parent_frame_id": {"type": "string"},
                            "child_frame_id": {"type": "string"},
                            "translation": {
                                "type": "object",
                                "properties": {k: {"type": "number"} for k in "xyz"},
                            },
                            "rotation": {
                                "type": "object",
                                "properties": {k: {"type": "number"} for k in "xyzw"},
                            },
                        },
                    },
                }
            },
        },
    ),
    T_IMAGE: (
        "foxglove.CompressedImage",
        {
            "type": "object",
            "properties": {
                "timestamp": _time,
                "frame_id": {"type": "string"},
                "data": {"type": "string", "contentEncoding": "base64"},
                "format": {"type": "string"},
            },
        },
    ),
}


def _dumps(obj: Any) -> bytes:
    return orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY)


def _ns(t: float) -> int:
    return int(round(t * 1e9)) if math.isfinite(t) else 0


def versions() -> dict[str, str]:
    """Versions of what shaped the numbers in a log."""
    out = {"spjctl": __version__, "python": platform.python_version(), "numpy": np.__version__}
    for pkg in ("mcap", "pybullet", "opencv-python-headless", "pydantic"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:  # pragma: no cover
            out[pkg] = "unknown"
    return out


def _tf(ns: int, parent: str, child: str, m: np.ndarray) -> dict[str, Any]:
    """One foxglove FrameTransform from a homogeneous transform, ``m`` flat (16,) row-major."""
    qx, qy, qz, qw = quaternion_from_matrix(m.reshape(4, 4)[:3, :3])
    return {
        "timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000},
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": {"x": float(m[3]), "y": float(m[7]), "z": float(m[11])},
        "rotation": {"x": qx, "y": qy, "z": qz, "w": qw},
    }


def _flat(a: np.ndarray | None) -> Any:
    # ravel() is a view of a contiguous array and a copy otherwise: orjson needs C order.
    return None if a is None else a.ravel()


def _image_payload(t: float, gray: np.ndarray, corners_px: np.ndarray | None) -> tuple[int, bytes] | None:
    """The /camera/image message of one frame (JPEG, corners drawn); None if encoding failed."""
    import cv2

    img = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR) if gray.ndim == 2 else gray.copy()
    if corners_px is not None:
        for i, (u, v) in enumerate(corners_px):
            cv2.circle(img, (int(round(u)), int(round(v))), 4, (0, 0, 255), -1)
            cv2.putText(img, str(i), (int(u) + 5, int(v) - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 255))
    ok, jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    if not ok:
        return None
    ns = _ns(t)
    msg = {
        "timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000},
        "frame_id": "camera",
        "data": base64.b64encode(jpg.tobytes()).decode(),
        "format": "jpeg",
    }
    return ns, _dumps(msg)


#: The arrays of one iteration row, in this order (flat float64, or None):
#: q, s, Z, cMo, eJe, cMo_true, qdot_cmd (None when held), qdot_applied, fMc_true, fMo_true
#: (fMo_true only when its transform must be written).
N_ARRAYS = 10


class _LogWriter:
    """The file side of a recording: the MCAP file, its channels and sequence numbers, and the
    one encoding of an iteration row into messages. It runs in the loop's process (inline
    writer) or in the writer process; both produce the same bytes from the same rows."""

    def __init__(self, path: Path, law: str, meta: dict[str, dict[str, str]]) -> None:
        self._f = open(path, "wb")
        # The lean writer (spjctl.mcap_writer): mcap's Writer.add_message alone cost
        # ~21 us per iteration, over the recorder's 10 % budget; the file is the same format.
        self._w = LeanMcapWriter(self._f, chunk_size=256 * 1024, library=f"spjctl {__version__}")
        self.law = law
        self._ch: dict[str, int] = {}
        for topic, (name, schema) in SCHEMAS.items():
            sid = self._w.register_schema(name=name, encoding="jsonschema", data=_dumps(schema))
            self._ch[topic] = self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        self._seq: dict[str, int] = dict.fromkeys(SCHEMAS, 0)
        for name, data in meta.items():
            self._w.add_metadata(name, data)
        self._w.flush()
        self._done = False

    def add(self, topic: str, ns: int, payload: bytes) -> None:
        seq = self._seq[topic]
        self._seq[topic] = seq + 1
        self._w.add_message(self._ch[topic], log_time=ns, data=payload, publish_time=ns, sequence=seq)

    def row(self, head: tuple[Any, ...], a: list[Any]) -> None:
        """Messages of one iteration: ``head`` = (k, t, valid, reason, out, image), ``a`` the
        :data:`N_ARRAYS` flat arrays; ``out`` = (sigma, mode, lam, delta, err_norm, err_inf,
        cond, rank, tie_break) of the control law (10)/(19), or None when the step held."""
        k, t, valid, reason, out, image = head
        ns = _ns(t)
        self.add(
            T_OBS,
            ns,
            _dumps(
                {
                    "k": k,
                    "t": t,
                    "q": a[0],
                    "s": a[1],
                    "Z": a[2],
                    "cMo": a[3],
                    "valid": valid,
                    "reason": reason,
                    "eJe": a[4],
                    "cMo_true": a[5],
                }
            ),
        )
        if out is None:
            ctrl: dict[str, Any] = {"k": k, "t": t, "law": self.law, "held": True}
            cmd = np.zeros_like(a[7])
        else:
            sigma, mode, lam, delta, err_norm, err_inf, cond, rank, tie_break = out
            ctrl = {
                "k": k,
                "t": t,
                "law": self.law,
                "sigma": sigma,
                "mode": mode,
                "lam": lam,
                "delta_deg": math.degrees(delta),
                "err_norm": err_norm,
                "err_inf": err_inf,
                "cond": cond,
                "rank": rank,
                "tie_break": tie_break,
                "held": False,
            }
            cmd = a[6]
        self.add(T_CTRL, ns, _dumps(ctrl))
        self.add(T_CMD, ns, _dumps({"k": k, "t": t, "qdot_cmd": cmd, "qdot_applied": a[7]}))
        if a[8] is not None:
            tfs = [_tf(ns, "world", "camera", a[8])]
            if a[9] is not None:
                tfs.append(_tf(ns, "world", "target", a[9]))
            self.add(T_TF, ns, _dumps({"transforms": tfs}))
        if image is not None:
            self.add(T_IMAGE, *image)

    def apply(self, op: tuple[Any, ...]) -> None:
        """A tail operation of a batch: ("m", topic, ns, payload) | ("f",) flush | ("c",) finish."""
        if op[0] == "m":
            self.add(op[1], op[2], op[3])
        elif op[0] == "f":
            self._w.flush()
        elif op[0] == "c":
            self.finish()

    def finish(self) -> None:
        if self._done:
            return
        self._done = True
        try:
            self._w.finish()
        finally:
            self._f.close()


_F64 = np.dtype(np.float64)


def _pack(rows: list[tuple[tuple[Any, ...], tuple[Any, ...]]]) -> tuple[list[Any], list[Any], bytes]:
    """Rows -> (heads, sizes, blob) for the writer process: the float64 arrays' bytes joined in
    one buffer, ``sizes`` the length of each (-1 for None; an array of another dtype travels
    as itself, so its JSON is unchanged)."""
    heads: list[Any] = []
    sizes: list[Any] = []
    parts: list[bytes] = []
    for head, arrays in rows:
        heads.append(head)
        for a in arrays:
            if a is None:
                sizes.append(-1)
            elif a.dtype is _F64 or a.dtype == _F64:
                sizes.append(a.size)
                parts.append(a.tobytes())  # C order, like ravel()
            else:
                sizes.append(a.ravel())
    return heads, sizes, b"".join(parts)


def _unpack(heads: list[Any], sizes: list[Any], blob: bytes) -> Any:
    """Inverse of :func:`_pack`: (head, arrays) per row, arrays as views of the blob."""
    flat = np.frombuffer(blob, dtype=np.float64)
    pos = j = 0
    for head in heads:
        arrays: list[Any] = []
        for n in sizes[j : j + N_ARRAYS]:
            if n.__class__ is not int:
                arrays.append(n)
            elif n < 0:
                arrays.append(None)
            else:
                arrays.append(flat[pos : pos + n])
                pos += n
        j += N_ARRAYS
        yield head, arrays


# ---------------------------------------------------------------------------
# The writer process: one per process, forked at the first recorder and reused by the
# next ones (fork costs ~3-5 ms in a process that holds PyBullet; an episode is ~40 ms).


class _WriterProcess:
    """A forked child that encodes, compresses and writes the batches of every recorder of
    this process, in the order sent (one pipe). It ignores SIGINT/SIGTERM (Ctrl-C reaches
    the whole process group: the loop's process handles it and closes its recorder) and
    finalizes every open log when the pipe reaches EOF (the loop's process died)."""

    def __init__(self) -> None:
        from multiprocessing.connection import Connection

        r_ops, w_ops = os.pipe()
        r_ack, w_ack = os.pipe()
        try:  # a whole batch (~1 KB per iteration) fits: the loop never waits on the child
            import fcntl

            fcntl.fcntl(w_ops, fcntl.F_SETPIPE_SZ, 1 << 20)
        except (ImportError, AttributeError, OSError):
            pass
        pid = os.fork()
        if pid == 0:  # the child: never returns into the caller's stack
            code = 0
            try:
                os.close(w_ops)
                os.close(r_ack)
                _serve(Connection(r_ops, writable=False), Connection(w_ack, readable=False))
            except BaseException:
                traceback.print_exc()
                code = 1
            finally:
                os._exit(code)
        os.close(r_ops)
        os.close(w_ack)
        self.pid = pid
        self.owner = os.getpid()
        self.tx = Connection(w_ops, readable=False)
        self.rx = Connection(r_ack, writable=False)
        self.lock = threading.Lock()
        self.next_id = 0

    def alive(self) -> bool:
        if self.owner != os.getpid():
            return False
        try:
            return os.waitpid(self.pid, os.WNOHANG) == (0, 0)
        except ChildProcessError:
            return False

    def send(self, msg: tuple[Any, ...]) -> None:
        self.tx.send_bytes(pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL))

    def wait_ack(self, timeout: float) -> Any:
        if not self.rx.poll(timeout):
            raise TimeoutError(f"the log writer process did not answer within {timeout:.0f} s")
        return pickle.loads(self.rx.recv_bytes())

    def kill(self) -> None:
        try:
            os.kill(self.pid, signal.SIGKILL)
            os.waitpid(self.pid, 0)
        except (ProcessLookupError, ChildProcessError):
            pass
        self.drop()

    def drop(self) -> None:
        """Close this process's ends (a forked child of the owner must not keep them open:
        the writer would never see EOF)."""
        for c in (self.tx, self.rx):
            try:
                c.close()
            except OSError:
                pass


def _serve(rx: Any, tx: Any) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    # The parent's objects were copied by fork: never collect (and finalize) any of them here.
    gc.freeze()
    writers: dict[int, _LogWriter] = {}
    errors: dict[int, str] = {}
    while True:
        try:
            msg = pickle.loads(rx.recv_bytes())
        except EOFError:
            break
        rid = msg[1]
        closing = False
        try:
            if msg[0] == "o":
                writers[rid] = _LogWriter(Path(msg[2]), msg[3], msg[4])
            else:
                _, _, heads, sizes, blob, tail = msg
                closing = any(op[0] == "c" for op in tail)
                w = writers.get(rid)
                if w is not None:
                    for head, arrays in _unpack(heads, sizes, blob):
                        w.row(head, arrays)
                    for op in tail:
                        w.apply(op)
        except Exception as exc:
            errors.setdefault(rid, f"{type(exc).__name__}: {exc}")
            w = writers.pop(rid, None)
            if w is not None:
                with contextlib.suppress(Exception):
                    w.finish()
        if closing:
            writers.pop(rid, None)
            try:
                tx.send_bytes(pickle.dumps(errors.pop(rid, None)))
            except OSError:
                pass
    for w in writers.values():  # the loop's process is gone: finalize what it sent
        with contextlib.suppress(Exception):
            w.finish()


_PROC: _WriterProcess | None = None
_PROC_LOCK = threading.Lock()


def _after_fork_in_child() -> None:
    global _PROC
    if _PROC is not None:
        _PROC.drop()
        _PROC = None


os.register_at_fork(after_in_child=_after_fork_in_child)


def _writer_process() -> _WriterProcess | None:
    """This process's writer child, started on first use; None where none can be made
    (daemonic workers such as Dask's or multiprocessing.Pool's, no fork, fork failed)."""
    global _PROC
    import multiprocessing

    if not hasattr(os, "fork") or multiprocessing.current_process().daemon:
        return None
    with _PROC_LOCK:
        if _PROC is not None and not _PROC.alive():
            _PROC.drop()
            _PROC = None
        if _PROC is None:
            try:
                _PROC = _WriterProcess()
            except OSError:
                return None
        return _PROC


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
            for head, arrays in rows:
                self._lw.row(head, [_flat(a) for a in arrays])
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
        op = ("m", T_EVENT, _ns(t), _dumps({"t": t, "kind": kind, "data": data}))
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


# ---------------------------------------------------------------------------
# Reading


class LogError(Exception):
    """A log that cannot be used at all (not MCAP, unreadable)."""


@dataclass
class LogData:
    path: Path
    messages: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    log_times: dict[str, list[int]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = False  # the file reached its footer
    problems: list[str] = field(default_factory=list)
    chunks_ok: int = 0
    chunks_bad: int = 0

    @property
    def schema_version(self) -> int | None:
        v = self.metadata.get("spjctl", {}).get("schema_version")
        return int(v) if v is not None and v.isdigit() else None

    @property
    def config(self) -> dict[str, Any]:
        meta = self.metadata.get("spjctl")
        if meta is None or "config" not in meta:
            raise LogError(f"{self.path}: no spjctl metadata (config) in this log")
        return orjson.loads(meta["config"])

    def topic(self, name: str) -> list[dict[str, Any]]:
        return self.messages.get(name, [])

    def end_event(self) -> dict[str, Any] | None:
        ends = [e for e in self.topic(T_EVENT) if e.get("kind") == "end"]
        return ends[-1] if ends else None

    def check_version(self) -> str | None:
        v = self.schema_version
        if v is None:
            return f"{self.path}: no spjctl schema version in the metadata"
        if v > SCHEMA_VERSION:
            return (
                f"{self.path}: written with log schema version {v}; this spjctl "
                f"{__version__} reads versions up to {SCHEMA_VERSION} (upgrade spjctl)"
            )
        return None


def read_log(path: str | Path, topics: set[str] | None = None) -> LogData:
    """Read every complete record of an MCAP file, tolerating damage.

    Raises :class:`LogError` only when the file is unreadable or not MCAP.
    """
    p = Path(path)
    try:
        f = open(p, "rb")
    except OSError as exc:
        raise LogError(f"{p}: cannot open: {exc.strerror}") from None
    with f:
        if f.read(len(MAGIC)) != MAGIC:
            raise LogError(f"{p}: not an MCAP file (bad magic bytes)")
        f.seek(0)
        data = LogData(p)
        channels: dict[int, str] = {}
        raw: list[Message] = []  # decoded at the end: a channel may be defined only in the summary
        reader = StreamReader(f, emit_chunks=True, record_size_limit=1 << 30)
        records = reader.records
        while True:
            try:
                rec = next(records)
            except StopIteration:
                break
            except Exception as exc:  # truncated tail: EndOfFile, struct.error, length limits, ...
                data.problems.append(
                    f"{p}: file ends inside a record near byte {f.tell()} ({type(exc).__name__}); "
                    f"kept {data.chunks_ok} complete chunk(s)"
                )
                break
            if isinstance(rec, Chunk):
                try:
                    inner = breakup_chunk(rec, validate_crc=True)
                except Exception as exc:
                    data.chunks_bad += 1
                    data.problems.append(
                        f"{p}: damaged chunk (log time {rec.message_start_time}-{rec.message_end_time} ns) "
                        f"skipped: {type(exc).__name__}: {exc}"
                    )
                    continue
                data.chunks_ok += 1
                for r in inner:
                    _take(r, data, channels, raw)
            elif isinstance(rec, Footer):
                data.complete = True
            else:
                _take(rec, data, channels, raw)
        if not data.complete and not data.problems:
            data.problems.append(f"{p}: file was not finalized (no footer)")
    _decode(raw, data, channels, topics)
    return data


def _take(r: Any, data: LogData, channels: dict[int, str], raw: list[Message]) -> None:
    if isinstance(r, Channel):
        channels[r.id] = r.topic
    elif isinstance(r, Message):
        raw.append(r)
    elif isinstance(r, Metadata):
        data.metadata[r.name] = dict(r.metadata)


def _decode(raw: list[Message], data: LogData, channels: dict[int, str], topics: set[str] | None) -> None:
    orphans = 0
    for r in raw:
        topic = channels.get(r.channel_id)
        if topic is None:
            orphans += 1
            continue
        if topics is not None and topic not in topics:
            continue
        try:
            msg = orjson.loads(r.data)
        except orjson.JSONDecodeError:
            data.problems.append(f"{data.path}: undecodable message on {topic} at {r.log_time} ns")
            continue
        data.messages.setdefault(topic, []).append(msg)
        data.log_times.setdefault(topic, []).append(r.log_time)
    if orphans:
        data.problems.append(f"{data.path}: {orphans} message(s) on channels whose definition was lost")


def recover(src: str | Path, dst: str | Path) -> LogData:
    """Rewrite every complete record of ``src`` into a finalized MCAP ``dst``."""
    data = read_log(src)
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library=f"spjctl {__version__} (recovered)")
        ch: dict[str, int] = {}
        for topic, (name, schema) in SCHEMAS.items():
            sid = w.register_schema(name=name, encoding="jsonschema", data=_dumps(schema))
            ch[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        for name, meta in data.metadata.items():
            w.add_metadata(name, meta)
        merged = []
        for topic, msgs in data.messages.items():
            if topic not in ch:
                continue
            for i, (m, t) in enumerate(zip(msgs, data.log_times[topic], strict=True)):
                merged.append((t, topic, i, m))
        merged.sort(key=lambda x: (x[0], list(SCHEMAS).index(x[1]), x[2]))
        for t, topic, i, m in merged:
            w.add_message(ch[topic], log_time=t, data=_dumps(m), publish_time=t, sequence=i)
        w.finish()
    return data
