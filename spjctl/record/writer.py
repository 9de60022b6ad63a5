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
from spjctl.record.ring import WALL, RowLayout, RowRing, block_records, finite_rows
from spjctl.record.schemas import (
    SCHEMAS,
    T_ANNOT,
    T_CALIB,
    T_CMD,
    T_CTRL,
    T_EVENT,
    T_IMAGE,
    T_LOG,
    T_OBS,
    T_SCENE,
    T_TF,
    T_URDF,
    _dumps,
    _ns,
    clean,
)
from spjctl.record.urdf import LinkTransforms, parse_urdf


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _tf(stamp: dict[str, int], parent: str, child: str, m: np.ndarray) -> dict[str, Any]:
    """One foxglove FrameTransform from a homogeneous transform, ``m`` flat (16,) row-major."""
    qx, qy, qz, qw = quaternion_from_matrix(m.reshape(4, 4)[:3, :3])
    return {
        "timestamp": stamp,
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": {"x": float(m[3]), "y": float(m[7]), "z": float(m[11])},
        "rotation": {"x": qx, "y": qy, "z": qz, "w": qw},
    }


def _tfq(stamp: dict[str, int], parent: str, child: str, xyz: Any, quat: Any) -> dict[str, Any]:
    return {
        "timestamp": stamp,
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": {"x": xyz[0], "y": xyz[1], "z": xyz[2]},
        "rotation": {"x": quat[0], "y": quat[1], "z": quat[2], "w": quat[3]},
    }


def _flat(a: np.ndarray | None) -> Any:
    # ravel() is a view of a contiguous array and a copy otherwise: orjson needs C order.
    return None if a is None else a.ravel()


def _jpeg(gray: np.ndarray) -> bytes | None:
    """The raw frame as JPEG (nothing drawn on it: the corners, s* and the feature trails go
    to ``/camera/annotations``, drawn by the viewer); None if encoding failed."""
    import cv2

    ok, jpg = cv2.imencode(".jpg", gray, [cv2.IMWRITE_JPEG_QUALITY, 85])
    return jpg.tobytes() if ok else None


def _image_message(ns: int, jpg: bytes) -> bytes:
    return _dumps(
        {"timestamp": _stamp(ns), "frame_id": "camera", "data": base64.b64encode(jpg).decode(), "format": "jpeg"}
    )


def _image_payload(t: float, gray: np.ndarray, corners_px: np.ndarray | None = None) -> tuple[int, bytes] | None:
    """The /camera/image message of one frame (raw JPEG); None if encoding failed."""
    jpg = _jpeg(gray)
    if jpg is None:
        return None
    ns = _ns(t)
    return ns, _image_message(ns, jpg)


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


_RED, _GREEN, _CYAN = (
    {"r": 1.0, "g": 0.15, "b": 0.15, "a": 1.0},
    {"r": 0.1, "g": 0.9, "b": 0.2, "a": 1.0},
    {"r": 0.2, "g": 0.7, "b": 1.0, "a": 0.9},
)
_CLEAR = {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.0}


class _Viz:
    """The static facts of a run the viewer needs (URDF, intrinsics, s*, target size) and the
    feature trails, kept on the writer's side. ``viz`` keys: urdf (text), intrinsics
    [px, py, u0, v0, width, height], s_star (normalized, flat), half_size (m)."""

    TRAIL_STEP_PX = 0.5  # a trail point is added when the feature moved this far (bounded size)

    def __init__(self, viz: dict[str, Any]) -> None:
        self.first = True
        self.urdf: str | None = viz.get("urdf")
        self.root, self.joints = parse_urdf(self.urdf) if self.urdf else ("", None)
        self.links = LinkTransforms(self.joints) if self.joints is not None else None
        self.trails_on = bool(viz.get("trails", True))  # only a camera with frames shows them
        intr = viz.get("intrinsics")
        self.intr = None if intr is None else [float(x) for x in intr]
        self.half_size: float | None = viz.get("half_size")
        self.s_star_px: list[dict[str, float]] = []
        if self.intr is not None and viz.get("s_star") is not None:
            self.s_star_px = [self._px(x, y) for x, y in np.asarray(viz["s_star"], dtype=float).reshape(-1, 2)]
        self.trails: list[list[dict[str, float]]] = []
        self.target: tuple[dict[str, float], dict[str, float]] | None = None  # its last transform

    def _px(self, x: float, y: float) -> dict[str, float]:
        px, py, u0, v0 = self.intr[:4]  # type: ignore[index]
        return {"x": px * float(x) + u0, "y": py * float(y) + v0}

    def trail(self, s: np.ndarray | None) -> None:
        if s is None or not np.isfinite(s).all():
            return
        pts = [self._px(x, y) for x, y in s.reshape(-1, 2)]
        if len(self.trails) != len(pts):
            self.trails = [[p] for p in pts]
            return
        for tr, p in zip(self.trails, pts, strict=True):
            last = tr[-1]
            if abs(p["x"] - last["x"]) + abs(p["y"] - last["y"]) >= self.TRAIL_STEP_PX:
                tr.append(p)

    def calibration(self, stamp: dict[str, int]) -> bytes:
        px, py, u0, v0, w, h = self.intr  # type: ignore[misc]
        return _dumps(
            {
                "timestamp": stamp,
                "frame_id": "camera",
                "width": int(w),
                "height": int(h),
                "distortion_model": "plumb_bob",
                "D": [0.0, 0.0, 0.0, 0.0, 0.0],  # the pinhole model the controller uses
                "K": [px, 0.0, u0, 0.0, py, v0, 0.0, 0.0, 1.0],
                "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                "P": [px, 0.0, u0, 0.0, 0.0, py, v0, 0.0, 0.0, 0.0, 1.0, 0.0],
            }
        )

    def annotations(self, stamp: dict[str, int], corners: Any) -> bytes:
        """Detected corners (red, numbered), desired features s* (green square), the trail of
        each feature s over the run so far (cyan), in pixels of the raw frame."""

        def pts(kind: int, points: list[dict[str, float]], color: dict[str, float], thick: float) -> dict[str, Any]:
            return {
                "timestamp": stamp, "type": kind, "points": points, "outline_color": color, "outline_colors": [],
                "fill_color": _CLEAR, "thickness": thick, "metadata": [],
            }

        points = [pts(3, tr, _CYAN, 1.5) for tr in self.trails if len(tr) > 1]
        if self.s_star_px:
            points += [pts(2, self.s_star_px, _GREEN, 1.5), pts(1, self.s_star_px, _GREEN, 6.0)]
        texts = []
        if corners is not None:
            c = [{"x": float(u), "y": float(v)} for u, v in np.asarray(corners, dtype=float).reshape(-1, 2)]
            points.append(pts(1, c, _RED, 8.0))
            texts = [
                {
                    "timestamp": stamp, "position": {"x": p["x"] + 6.0, "y": p["y"] - 6.0}, "text": str(i),
                    "font_size": 14.0, "text_color": _RED, "background_color": _CLEAR, "metadata": [],
                }
                for i, p in enumerate(c)
            ]
        return _dumps({"timestamp": stamp, "circles": [], "points": points, "texts": texts, "metadata": []})

    def scene(self, stamp: dict[str, int]) -> bytes:
        """The target: its square (a 2 mm plate in the target frame) and its 4 points."""
        h = float(self.half_size)  # type: ignore[arg-type]
        ident = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}

        def at(x: float, y: float) -> dict[str, Any]:
            return {"position": {"x": x, "y": y, "z": 0.0}, "orientation": ident["orientation"]}

        entity = {
            "timestamp": stamp, "frame_id": "target", "id": "target", "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": True, "metadata": [], "arrows": [], "cylinders": [], "lines": [], "triangles": [],
            "texts": [], "models": [],
            "cubes": [{"pose": ident, "size": {"x": 2 * h, "y": 2 * h, "z": 0.002},
                       "color": {"r": 0.9, "g": 0.9, "b": 0.9, "a": 0.8}}],
            "spheres": [
                {"pose": at(x, y), "size": {"x": 0.01, "y": 0.01, "z": 0.01}, "color": _RED}
                for x, y in ((-h, -h), (h, -h), (h, h), (-h, h))
            ],
        }
        return _dumps({"deletions": [], "entities": [entity]})


class _LogWriter:
    """The file side of a recording: the MCAP file, its channels, and the one encoding of an
    iteration row into messages. It runs in the loop's process (inline writer) or in the
    writer process; both produce the same bytes from the same rows.

    The MCAP writer is foxglove-sdk's (Rust): ~1.5-3 us per message against ~7-12 us for
    the `mcap` package's Python writer on the same messages (docs/BENCHMARKS.md), chunk and
    data-section CRCs, summary, message and chunk indexes. Sequence numbers are its own
    (per channel, from 1); publish time = log time.
    """

    #: Channels made at open (every log has them); the others on their first message, so a
    #: viewer (and a live client) sees no channel that never carries anything.
    EAGER = (T_OBS, T_CTRL, T_CMD, T_EVENT, T_TF)

    def __init__(
        self, path: Path, law: str, meta: dict[str, dict[str, str]], viz: dict[str, Any] | None = None
    ) -> None:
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
        self._log: dict[str, Any] = {}  # topic -> the channel's native log
        for topic in self.EAGER:
            self._channel(topic)
        for name, data in meta.items():
            self._w.write_metadata(name, data)
        self.flush()
        self._done = False
        self._off = 0  # added to every log time and stamp: wall-clock ns at run time 0 (real-time runs)
        self._viz = _Viz(viz or {})
        self._live: Any = None
        live = (viz or {}).get("live")
        if live is not None:
            from spjctl.record.live import LiveServer

            self._live = LiveServer(live[0], live[1], eager=self.EAGER)

    def _channel(self, topic: str) -> Any:
        import foxglove

        name, schema = SCHEMAS[topic]
        sch = foxglove.Schema(name=name, encoding="jsonschema", data=_dumps(schema))
        ch = self._ch[topic] = foxglove.Channel(topic, schema=sch, message_encoding="json", context=self._ctx)
        return ch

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
        log = self._log.get(topic)
        if log is None:
            log = self._log[topic] = self._channel(topic).base.log
        # The SDK's native log(bytes, log_time): what Channel.log calls for bytes, without its
        # Python checks (2.5 us a message, ~10 us of the writer's ~40 us an iteration).
        log(payload, ns)
        if self._live is not None:
            self._live.log(topic, ns, payload)

    def row(self, head: tuple[Any, ...], a: list[Any], finite: bool) -> None:
        """Messages of one iteration: ``head`` = (k, t, valid, reason, out, image), ``a`` the
        :data:`N_ARRAYS` flat arrays; ``out`` = (sigma, mode, lam, delta, err_norm, err_inf,
        cond, rank, tie_break) of the control law (10)/(19), or None when the step held.
        ``finite``: the caller checked that every array is finite (the writer process checks
        a whole batch at once), so only None values need leaving out."""
        k, t, valid, reason, out, image = head
        ns = _ns(t) + self._off
        viz = self._viz
        if viz.first:
            viz.first = False
            self._statics(ns, a[9] is not None)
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
            # clean() keeps finite Python floats, ints, bools and strings as they are: skipped
            # when those are all there is (the ring's rows always; 5 us of the writer's row).
            d = ctrl["delta_deg"]
            if (t.__class__ is float and lam.__class__ is float and err_norm.__class__ is float
                    and err_inf.__class__ is float and cond.__class__ is float and sigma.__class__ is int
                    and rank.__class__ is int and tie_break.__class__ is bool and mode.__class__ is str
                    and math.isfinite(t + lam + d + err_norm + err_inf + cond)):
                self.add(T_CTRL, ns, _dumps(ctrl))
            else:
                self.add(T_CTRL, ns, _dumps(clean(ctrl)))
        if out is None:
            self.add(T_CTRL, ns, _dumps(clean(ctrl)))
        cmd_msg = {"k": k, "t": t, "qdot_cmd": cmd, "qdot_applied": a[7]}
        self.add(T_CMD, ns, _dumps(cmd_msg if finite else clean(cmd_msg)))
        stamp = _stamp(ns)
        if viz.joints is not None:
            # The arm as the URDF draws it: world -> root, then one transform per joint at q;
            # the camera frame is the URDF's camera link (the model's eMc).
            if finite or np.isfinite(a[0]).all():  # (finite: every array of the row is)
                tfs = [_tfq(stamp, "world", viz.root, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))]
                tfs += viz.links(stamp, a[0])
                if a[9] is not None and np.isfinite(a[9]).all():
                    m = _tf(stamp, "world", "target", a[9])
                    viz.target = (m["translation"], m["rotation"])
                if viz.target is not None:  # every iteration: a viewer that seeks finds it anywhere
                    tfs.append({"timestamp": stamp, "parent_frame_id": "world", "child_frame_id": "target",
                                "translation": viz.target[0], "rotation": viz.target[1]})
                self.add(T_TF, ns, _dumps({"transforms": tfs}))
        elif a[8] is not None and np.isfinite(a[8]).all():  # foxglove.FrameTransform has no "unset"
            tfs = [_tf(stamp, "world", "camera", a[8])]
            if a[9] is not None:
                tfs.append(_tf(stamp, "world", "target", a[9]))
            self.add(T_TF, ns, _dumps({"transforms": tfs}))
        if viz.trails_on and viz.intr is not None:
            viz.trail(a[1])
        if image is not None:
            jpg, corners = image
            self.add(T_IMAGE, ns, _image_message(ns, jpg))
            if viz.intr is not None:
                self.add(T_CALIB, ns, viz.calibration(stamp))
                self.add(T_ANNOT, ns, viz.annotations(stamp, corners))

    def _statics(self, ns: int, target: bool) -> None:
        """What does not change in a run, once, at its first iteration: the URDF, the camera's
        calibration (the 3D panel draws its frustum), the target's square."""
        viz, stamp = self._viz, _stamp(ns)
        if viz.urdf is not None:
            self.add(T_URDF, ns, _dumps({"data": viz.urdf}))
        if viz.intr is not None:
            self.add(T_CALIB, ns, viz.calibration(stamp))
        if target and viz.half_size is not None:
            self.add(T_SCENE, ns, viz.scene(stamp))

    def _event_log(self, ns: int, payload: bytes) -> None:
        """The event again as a foxglove.Log line (the Log panel), level by kind."""
        import orjson

        ev = orjson.loads(payload)
        kind, data = ev.get("kind", "?"), ev.get("data", {})
        if kind == "mode_switch":
            text = f"mode_switch at k={data.get('k')}: sigma {data.get('from')} -> {data.get('to')}"
        elif kind in ("safety_stop", "end"):
            text = f"{kind}: {data.get('reason', '?')} ({data.get('detail', '')})"
        else:
            text = f"{kind}: " + orjson.dumps(data).decode()
        level = 3 if kind == "safety_stop" and data.get("reason") not in ("converged", "settled") else 2
        if kind == "end" and data.get("reason") not in ("converged", "settled", None):
            level = 4
        msg = {"timestamp": _stamp(ns), "level": level, "message": text, "name": "spjctl", "file": "", "line": 0}
        self.add(T_LOG, ns, _dumps(msg))

    def apply(self, op: tuple[Any, ...]) -> None:
        """A tail operation of a batch: ("m", topic, ns, payload) | ("f",) flush | ("c",) finish
        (| ("s",): the writer process answers once the batch is written)."""
        if op[0] == "m":
            ns = op[2] + self._off
            self.add(op[1], ns, op[3])
            if op[1] == T_EVENT:
                self._event_log(ns, op[3])
        elif op[0] == "w":  # a real-time run: log times on the wall clock from here on
            self._off = int(op[1])
            self._w.write_metadata("spjctl.log_time", {"wall_clock_offset_ns": str(self._off)})
        elif op[0] == "f":
            self.flush()
        elif op[0] == "c":
            self.finish()

    def finish(self) -> None:
        if self._done:
            return
        self._done = True
        try:
            if self._live is not None:
                self._live.stop()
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


def record_row(rec: Any, ring: Any, image_every: int) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
    """The numbers of one :class:`~spjctl.sink.IterationRecord` as :meth:`_LogWriter.row` takes
    them (the slow path, and the reference the ring's rows are tested against), and what only
    the loop's side can decide: whether the target's transform goes out (the target does not
    move: once, and again if it ever changes, tracked in ``ring.target_M``, shared with the
    ring's rows; Foxglove keeps the latest transform of each frame) and the frame's JPEG."""
    obs, out = rec.obs, rec.out
    fMc, fMo = obs.fMc_true, None
    if fMc is not None and obs.fMo_true is not None and obs.fMo_true is not ring.target_M:
        fMo = ring.target_M = obs.fMo_true
    image = None
    if obs.image is not None and image_every and rec.k % image_every == 0:
        jpg = _jpeg(obs.image)
        image = None if jpg is None else (jpg, obs.corners_px)
    if out is None:
        head = (rec.k, obs.t, obs.valid, obs.reason, None, image)
        qdot = None
    else:
        o = (out.sigma, out.mode, out.lam, out.delta, out.err_norm, out.err_inf, out.cond, out.rank, out.tie_break)
        head = (rec.k, obs.t, obs.valid, obs.reason, o, image)
        qdot = out.qdot
    return head, (obs.q, obs.s, obs.Z, obs.cMo, rec.eJe, obs.cMo_true, qdot, rec.applied, fMc, fMo)


def write_ring_rows(lw: _LogWriter, layout: RowLayout, blocks: list[np.ndarray], reasons: list[str]) -> int:
    """Encode ring rows (one or two blocks, in order) into ``lw``; how many."""
    n = 0
    for blk in blocks:
        for (head, arrays), finite in zip(block_records(layout, blk, reasons), finite_rows(layout, blk).tolist(),
                                          strict=True):
            lw.row(head, arrays, finite)
        n += len(blk)
    return n


# ---------------------------------------------------------------------------
# The writer process: one per process, forked at the first recorder and reused by the
# next ones (fork costs ~3-5 ms in a process that holds PyBullet; an episode is ~40 ms).


class _WriterProcess:
    """A forked child that encodes, compresses and writes the iterations of every recorder of
    this process. Each open log has a ring of rows in shared memory (a slot of :attr:`arena`,
    an anonymous shared mapping made before the fork: no name, nothing left behind by a kill)
    that the loop fills and the child reads on its own, every :data:`POLL_S`; everything else
    (opening, events, frames, rare rows, flush, close) comes down one pipe, each message saying
    how many rows of its log come before it. The child ignores SIGINT/SIGTERM (Ctrl-C reaches
    the whole process group: the loop's process handles it and closes its recorder) and, when
    the pipe reaches EOF (the loop's process died), writes every row the loop committed and
    finalizes every open log."""

    SLOTS = 8  # logs open at once per process with a ring (more: the inline writer)
    SLOT_BYTES = 4 << 20  # ~3,700 rows of a 6-joint, 4-point run (1.1 KB a row)

    def __init__(self) -> None:
        import mmap
        from multiprocessing.connection import Connection

        # Pages are allocated on first touch; a slot is reused by the next recorder (warm).
        self.arena = mmap.mmap(-1, self.SLOTS * self.SLOT_BYTES)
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
                _serve(Connection(r_ops, writable=False), Connection(w_ack, readable=False), self.arena,
                       self.SLOT_BYTES)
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
        self.free_slots = list(range(self.SLOTS - 1, -1, -1))
        self.off_cpu: int | None = None  # the CPU the writer is kept off (keep_off_this_cpu)
        self.errors: dict[int, str] = {}  # rid -> the first error of that log
        self.acks: dict[int, str | None] = {}

    def ring(self, layout: RowLayout) -> tuple[int, RowRing] | None:
        """A free slot of the arena as an empty ring of ``layout`` (None: all in use)."""
        with self.lock:
            if not self.free_slots:
                return None
            slot = self.free_slots.pop()
        ring = RowRing(layout, self.arena, slot * self.SLOT_BYTES, self.SLOT_BYTES)
        ring.reset()
        return slot, ring

    def keep_off_this_cpu(self) -> None:
        """Let the writer run on every CPU this process may use but the one it runs on now (the
        loop's), if there is another; again only when the loop has moved. Measured (180 deg held
        1,500 it, load 1.7 on 2 cores, paired): the recording's wall-clock cost per iteration
        35 us unpinned (16-48: the woken writer often time-shared the loop's core) and 20.5 us
        pinned (17-23), the loop thread's CPU 10.3 vs 9.7 us."""
        cpu = _current_cpu()
        if cpu is None or cpu == self.off_cpu:
            return
        self.off_cpu = cpu
        with contextlib.suppress(AttributeError, OSError):
            allowed = os.sched_getaffinity(0)
            if len(allowed) > 1:
                os.sched_setaffinity(self.pid, allowed - {cpu})

    def give_back(self, slot: int) -> None:
        """The slot's log was closed and acknowledged: the child reads it no more."""
        with self.lock:
            self.free_slots.append(slot)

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


def _current_cpu() -> int | None:
    """The CPU this thread runs on now (Linux: field 39 of /proc/thread-self/stat)."""
    try:
        with open("/proc/thread-self/stat", "rb") as f:
            return int(f.read().rsplit(b")", 1)[1].split()[36])
    except (OSError, ValueError, IndexError):
        return None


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


#: How often the writer process looks at the rings when no message wakes it (a live viewer
#: sees a row this late at most, plus its encoding). Measured (bench --only recording, load 5):
#: 2 ms cost the writer ~4 us more CPU per iteration in wake-ups than 20 ms, and the loop more
#: wall time; 50 ms made the final safety stop wait longer for the backlog.
POLL_S = 0.02


class _OpenLog:
    """The writer process's side of one open log: its writer, its ring and how far it got,
    the reason strings the loop named, and when to close the open chunk: after the row at
    which the loop's wall clock (each row carries it) passed ``flush_period_s`` since the last
    flush, as when the loop's process said when (the chunks of a run are laid out as before),
    and on this process's own clock for anything else unflushed (an event with no rows after)."""

    def __init__(self, w: _LogWriter, ring: RowRing | None, flush_period: float, wall0: float = 0.0) -> None:
        self.w, self.ring = w, ring
        self.done = 0
        self.reasons = [""]
        self.flush_period = flush_period
        self.flushed_at = time.monotonic()
        self.flushed_wall = wall0  # the loop's wall clock at the last flush (its open at first)
        self.last_wall = wall0
        self.dirty = False

    def catch_up(self, upto: int) -> None:
        """Encode the ring's rows up to ``upto`` (committed by the loop), then free them."""
        ring = self.ring
        if ring is None or upto <= self.done:
            return
        period, layout = self.flush_period, ring.layout
        for blk in ring.block(self.done, upto):
            start = 0
            walls = blk[:, WALL].tolist()
            for i, wall in enumerate(walls):
                if wall - self.flushed_wall >= period:
                    write_ring_rows(self.w, layout, [blk[start : i + 1]], self.reasons)
                    self._flush(wall)
                    start = i + 1
            if start < len(blk):
                write_ring_rows(self.w, layout, [blk[start:]], self.reasons)
                self.dirty = True
            self.last_wall = walls[-1]
        self.done = upto
        ring.done(upto)

    def _flush(self, wall: float) -> None:
        self.w.flush()
        self.flushed_at, self.flushed_wall, self.dirty = time.monotonic(), wall, False

    def apply(self, op: tuple[Any, ...]) -> None:
        if op[0] == "r":  # the id of a reason string (the next one)
            self.reasons.append(op[1])
            return
        self.w.apply(op)
        if op[0] == "f":
            self.flushed_at, self.flushed_wall, self.dirty = time.monotonic(), self.last_wall, False
        elif op[0] == "m":
            self.dirty = True

    def flush_due(self, now: float) -> float:
        """Flush if this process's clock passed the period with something unflushed; seconds
        until that is due."""
        if not self.dirty:
            return self.flush_period
        left = self.flushed_at + self.flush_period - now
        if left <= 0:
            self._flush(self.last_wall)
            return self.flush_period
        return left


def _batch_scheduling() -> None:
    """Linux SCHED_BATCH for the writer process: it never preempts the loop when it wakes up.
    Measured: a pipe write wakes its reader "synchronously" (the kernel runs the woken writer
    on the loop's core at once), and the loop's 200-byte event write then returned only after
    the writer had encoded its backlog: 5-12 ms per mode_switch event, 60-190 us with
    SCHED_BATCH (load 4.6 on 2 cores). Same priority otherwise; allowed without privileges."""
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))


def _serve(rx: Any, tx: Any, arena: Any = None, slot_bytes: int = 0) -> None:
    _batch_scheduling()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    # The parent's objects were copied by fork: never collect (and finalize) any of them here.
    gc.freeze()
    logs: dict[int, _OpenLog] = {}
    errors: dict[int, str] = {}

    def failed(rid: int, exc: BaseException) -> None:
        first = rid not in errors
        errors.setdefault(rid, error_text(exc))
        lg = logs.pop(rid, None)
        if lg is not None:
            if lg.ring is not None:
                lg.ring.fail()
            with contextlib.suppress(Exception):
                lg.w.finish()
        if first:  # tell the loop at once: a run that cannot be recorded must stop
            with contextlib.suppress(OSError):
                tx.send_bytes(pickle.dumps(("e", rid, errors[rid])))

    def handle(msg: tuple[Any, ...]) -> None:
        rid = msg[1]
        closing = syncing = False
        try:
            if msg[0] == "o":
                _, _, path, law, meta, viz, ring_spec = msg
                ring = None
                flush_period = 1.0
                if ring_spec is not None:
                    slot, n_joints, n_points, flush_period, wall0 = ring_spec
                    ring = RowRing(RowLayout(n_joints, n_points), arena, slot * slot_bytes, slot_bytes)
                else:
                    wall0 = time.monotonic()
                logs[rid] = _OpenLog(_LogWriter(Path(path), law, meta, viz), ring, flush_period, wall0)
            else:
                _, _, upto, heads, sizes, blob, tail = msg
                closing = any(op[0] == "c" for op in tail)
                syncing = any(op[0] == "s" for op in tail)  # the sender waits until this is written
                lg = logs.get(rid)
                if lg is not None:
                    lg.catch_up(upto)  # the rows before this message first
                    if heads:
                        finite = _all_finite(sizes, blob)
                        for head, arrays in _unpack(heads, sizes, blob):
                            lg.w.row(head, arrays, finite)
                        lg.dirty = True
                    for op in tail:
                        lg.apply(op)
                    lg.w.check()  # a write error inside the SDK's log() raises nowhere else
        except Exception as exc:
            failed(rid, exc)
        if closing:
            logs.pop(rid, None)
            with contextlib.suppress(OSError):
                tx.send_bytes(pickle.dumps(("a", rid, errors.pop(rid, None))))
        elif syncing:  # answered like a close, the log stays open
            with contextlib.suppress(OSError):
                tx.send_bytes(pickle.dumps(("a", rid, errors.get(rid))))

    eof = False
    timeout: float | None = None
    while not eof:
        ready = rx.poll(timeout)
        # The rings' counters before the messages: a row committed before this read was
        # committed after every message sent before it, which the drain below takes first.
        counts = [(rid, lg.ring.committed()) for rid, lg in logs.items() if lg.ring is not None]
        while ready:
            try:
                msg = pickle.loads(rx.recv_bytes())
            except EOFError:
                eof = True
                break
            handle(msg)
            ready = rx.poll(0)
        for rid, upto in counts:
            lg = logs.get(rid)
            if lg is not None and upto > lg.done:
                try:
                    lg.catch_up(upto)
                    lg.w.check()
                except Exception as exc:
                    failed(rid, exc)
        now = time.monotonic()
        timeout = None if not logs else POLL_S
        for rid, lg in list(logs.items()):
            try:
                timeout = min(timeout, lg.flush_due(now))  # type: ignore[type-var]
            except Exception as exc:
                failed(rid, exc)
    for lg in logs.values():  # the loop's process is gone: write what it committed, finalize
        with contextlib.suppress(Exception):
            if lg.ring is not None:
                lg.catch_up(lg.ring.committed())
            lg.w.finish()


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

