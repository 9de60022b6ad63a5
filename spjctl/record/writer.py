"""The file side of a recording: encoding iteration rows into MCAP messages, inline or in a
forked writer process (one per process, reused by every recorder of that process)."""

from __future__ import annotations

import base64
import contextlib
import gc
import math
import os
import pickle
import signal
import threading
import time
import traceback
from pathlib import Path
from typing import Any

import numpy as np

from spjctl.geometry import quaternion_from_matrix
from spjctl.record.schemas import SCHEMAS, T_CMD, T_CTRL, T_IMAGE, T_OBS, T_TF, _dumps, _ns, clean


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
_OPTIONAL_OBS = ("cMo", "eJe", "cMo_true")


class _File:
    """The file under the MCAP writer. foxglove-sdk's writer turns an I/O error into a
    generic "MCAP error" (and, given a path, a full disk went unreported until close): this
    wrapper keeps the first OSError itself, so the recorder can name it (ENOSPC, EROFS...)."""

    def __init__(self, path: Path) -> None:
        self._f = open(path, "wb")
        self.error: OSError | None = None

    def write(self, data: bytes | bytearray) -> int:
        try:
            return self._f.write(data)
        except OSError as exc:
            self.error = self.error or exc
            raise

    def seek(self, offset: int, whence: int = 0) -> int:
        try:  # a buffered seek writes the buffer out first
            return self._f.seek(offset, whence)
        except OSError as exc:
            self.error = self.error or exc
            raise

    def flush(self) -> None:
        try:
            self._f.flush()
        except OSError as exc:
            self.error = self.error or exc
            raise

    def close(self) -> None:
        try:
            self._f.close()
        except OSError as exc:
            self.error = self.error or exc


_HELD_FIELDS = dict.fromkeys(("sigma", "mode", "lam", "delta_deg", "err_norm", "err_inf", "cond", "rank", "tie_break"))


class _LogWriter:
    """The file side of a recording: the MCAP file, its channels, and the one encoding of an
    iteration row into messages. It runs in the loop's process (inline writer) or in the
    writer process; both produce the same bytes from the same rows.

    The MCAP writer is foxglove-sdk's (Rust): ~1.5-3 us per message against ~7-12 us for
    the `mcap` package's Python writer on the same messages (docs/BENCHMARKS.md), chunk and
    data-section CRCs, summary, message and chunk indexes. Sequence numbers are its own
    (per channel, from 1); publish time = log time.
    """

    def __init__(self, path: Path, law: str, meta: dict[str, dict[str, str]]) -> None:
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        self._f = _File(path)
        self._ctx = foxglove.Context()  # one per file: its channels reach this file only
        opts = MCAPWriteOptions(
            compression=MCAPCompression.Zstd,
            chunk_size=256 * 1024,
            compression_level=1,  # 2x faster than 3 on these JSON chunks, ~10 % more bytes
            compression_threads=0,  # no thread pool: one writer per core is enough
            calculate_data_section_crc=True,
        )
        self._w = foxglove.open_mcap(self._f, context=self._ctx, writer_options=opts)
        self.law = law
        self._ch: dict[str, Any] = {}
        for topic, (name, schema) in SCHEMAS.items():
            sch = foxglove.Schema(name=name, encoding="jsonschema", data=_dumps(schema))
            self._ch[topic] = foxglove.Channel(topic, schema=sch, message_encoding="json", context=self._ctx)
        for name, data in meta.items():
            self._w.write_metadata(name, data)
        self.flush()
        self._done = False

    def check(self) -> None:
        """Raise the I/O error the file met, if any (the SDK's log() does not raise)."""
        if self._f.error is not None:
            e = self._f.error
            raise OSError(e.errno, e.strerror or str(e))

    def flush(self) -> None:
        try:
            self._w.flush()
        except RuntimeError as exc:
            self.check()
            raise OSError(f"MCAP writer: {exc}") from None
        self.check()

    def add(self, topic: str, ns: int, payload: bytes) -> None:
        self._ch[topic].log(payload, log_time=ns)

    def row(self, head: tuple[Any, ...], a: list[Any], finite: bool = False) -> None:
        """Messages of one iteration: ``head`` = (k, t, valid, reason, out, image), ``a`` the
        :data:`N_ARRAYS` flat arrays; ``out`` = (sigma, mode, lam, delta, err_norm, err_inf,
        cond, rank, tie_break) of the control law (10)/(19), or None when the step held.
        ``finite``: the caller checked that every array is finite (the writer process checks
        a whole batch at once), so only None values need leaving out."""
        k, t, valid, reason, out, image = head
        ns = _ns(t)
        obs = {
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
        finite = finite and math.isfinite(t)
        if finite:
            unset = [key for key in _OPTIONAL_OBS if obs[key] is None]
            if unset:
                for key in unset:
                    del obs[key]
                obs["unset"] = unset
        else:
            obs = clean(obs)
        self.add(T_OBS, ns, _dumps(obs))
        if out is None:
            # Every field the schema documents: the law's, which did not run, listed in unset.
            ctrl: dict[str, Any] = {"k": k, "t": t, "law": self.law, **_HELD_FIELDS, "held": True}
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
        self.add(T_CTRL, ns, _dumps(clean(ctrl)))
        cmd_msg = {"k": k, "t": t, "qdot_cmd": cmd, "qdot_applied": a[7]}
        self.add(T_CMD, ns, _dumps(cmd_msg if finite else clean(cmd_msg)))
        if a[8] is not None and np.isfinite(a[8]).all():  # foxglove.FrameTransform has no "unset"
            tfs = [_tf(ns, "world", "camera", a[8])]
            if a[9] is not None:
                tfs.append(_tf(ns, "world", "target", a[9]))
            self.add(T_TF, ns, _dumps({"transforms": tfs}))
        if image is not None:
            self.add(T_IMAGE, *image)

    def apply(self, op: tuple[Any, ...]) -> None:
        """A tail operation of a batch: ("m", topic, ns, payload) | ("f",) flush | ("c",) finish
        (| ("s",): the writer process answers once the batch is written)."""
        if op[0] == "m":
            self.add(op[1], op[2], op[3])
        elif op[0] == "f":
            self.flush()
        elif op[0] == "c":
            self.finish()

    def finish(self) -> None:
        if self._done:
            return
        self._done = True
        try:
            try:
                self._w.close()
            except RuntimeError as exc:
                self.check()
                raise OSError(f"MCAP writer: {exc}") from None
            for ch in self._ch.values():
                ch.close()
        finally:
            self._f.close()
        self.check()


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


def error_text(exc: BaseException) -> str:
    """One line naming what went wrong with the file (errno name for OS errors)."""
    if isinstance(exc, OSError) and exc.errno is not None:
        import errno as _errno

        name = _errno.errorcode.get(exc.errno, str(exc.errno))
        return f"{exc.strerror or exc} ({name})"
    return f"{type(exc).__name__}: {exc}"


def _all_finite(sizes: list[Any], blob: bytes) -> bool:
    """Whether every float of a packed batch is finite (one pass over the whole buffer)."""
    if not np.isfinite(np.frombuffer(blob, dtype=np.float64)).all():
        return False
    return all(n.__class__ is int or n.dtype.kind != "f" or np.isfinite(n).all() for n in sizes)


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
                _close_inherited(r_ops, w_ack)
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
        self.errors: dict[int, str] = {}  # rid -> the first error of that log
        self.acks: dict[int, str | None] = {}

    def alive(self) -> bool:
        if self.owner != os.getpid():
            return False
        try:
            return os.waitpid(self.pid, os.WNOHANG) == (0, 0)
        except ChildProcessError:
            return False

    def send(self, msg: tuple[Any, ...]) -> None:
        self.tx.send_bytes(pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL))

    def poll(self, timeout: float = 0.0) -> None:
        """Take the child's messages that have arrived: ("e", rid, error) as soon as a log
        fails, ("a", rid, error | None) when a log was closed."""
        while self.rx.poll(timeout):
            kind, rid, err = pickle.loads(self.rx.recv_bytes())
            if kind == "e":
                self.errors.setdefault(rid, err)
            else:
                self.acks[rid] = err
            timeout = 0.0

    def wait_ack(self, rid: int, timeout: float) -> Any:
        deadline = time.monotonic() + timeout
        while rid not in self.acks:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"the log writer process did not answer within {timeout:.0f} s")
            self.poll(left)
        self.errors.pop(rid, None)
        return self.acks.pop(rid)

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


def _close_inherited(*keep: int) -> None:
    """Close every descriptor the child inherited but its pipes and stdio: above all the
    flock'ed log files of the recorders open at the fork (a lock lives as long as any holder
    of its descriptor, so the child would lock those paths for its whole life), and the
    parent's sockets (a simulator's, a robot's), which the child must never touch."""
    lo = 3
    for fd in sorted(keep):
        os.closerange(lo, fd)
        lo = fd + 1
    os.closerange(lo, 1 << 16)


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
        closing = syncing = False
        try:
            if msg[0] == "o":
                writers[rid] = _LogWriter(Path(msg[2]), msg[3], msg[4])
            else:
                _, _, heads, sizes, blob, tail = msg
                closing = any(op[0] == "c" for op in tail)
                syncing = any(op[0] == "s" for op in tail)  # the sender waits until this is written
                w = writers.get(rid)
                if w is not None:
                    finite = _all_finite(sizes, blob)
                    for head, arrays in _unpack(heads, sizes, blob):
                        w.row(head, arrays, finite)
                    for op in tail:
                        w.apply(op)
                    w.check()  # a write error inside the SDK's log() raises nowhere else
        except Exception as exc:
            first = rid not in errors
            errors.setdefault(rid, error_text(exc))
            w = writers.pop(rid, None)
            if w is not None:
                with contextlib.suppress(Exception):
                    w.finish()
            if first:  # tell the loop at once: a run that cannot be recorded must stop
                with contextlib.suppress(OSError):
                    tx.send_bytes(pickle.dumps(("e", rid, errors[rid])))
        if closing:
            writers.pop(rid, None)
            try:
                tx.send_bytes(pickle.dumps(("a", rid, errors.pop(rid, None))))
            except OSError:
                pass
        elif syncing:  # answered like a close, the log stays open
            with contextlib.suppress(OSError):
                tx.send_bytes(pickle.dumps(("a", rid, errors.get(rid))))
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

