"""The messages of the viewer's channels and of the rows, decoded from real logs (the inline
writer, read back with the official ``mcap`` reader and json), against values derived by hand:
feature trails point by point (the 0.5 px step exactly, a move in y alone, a lost frame), the
JPEG's quality from its quantization table, annotations without detections, the arm drawn on a
frame that lost its features, a real arm (no ground truth) without a target, every channel's
schema, one channel per topic, two logs open at once, chunk compression and the run-time flush
boundary, a float32 array with a NaN, empty arrays, the kinematic model in the metadata.

Written against the decoded messages only, so they hold for any encoder that writes the same
log (the encoders are being rewritten for speed)."""

from __future__ import annotations

import json
import math
import os
import stat
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from spjctl.config import load_config
from spjctl.controller import ControlOutput
from spjctl.driver import DriverInfo, Observation
from spjctl.record import McapRecorder
from spjctl.record.schemas import SCHEMAS
from spjctl.sink import IterationRecord

# Intrinsics that are powers of two: pixel coordinates px x + u0 are exact in binary, so the trail's
# 0.5 px step can be met exactly.
PX, PY, U0, V0 = 1024.0, 512.0, 320.0, 240.0
S_STAR = [[0.125, 0.25], [-0.125, 0.25], [-0.125, -0.25], [0.125, -0.25]]
ONE_LINK = """<robot name="one">
  <link name="base_link"/><link name="link1"/><link name="camera"/>
  <joint name="j1" type="revolute"><parent link="base_link"/><child link="link1"/>
    <origin xyz="0 0 0.5"/><axis xyz="0 0 1"/></joint>
  <joint name="j2" type="revolute"><parent link="link1"/><child link="camera"/>
    <origin xyz="0.25 0 0"/><axis xyz="1 0 0"/></joint>
</robot>"""
FMO = np.array([[1.0, 0, 0, 0.5], [0, 1, 0, 0.25], [0, 0, 1, 2.0], [0, 0, 0, 1]])
FMC = np.array([[1.0, 0, 0, 1.0], [0, 1, 0, 2.0], [0, 0, 1, 3.0], [0, 0, 0, 1]])


def _info(urdf: str | None = ONE_LINK, intrinsics: Any = (PX, PY, U0, V0, 640, 480),
          kinematics: Any = None) -> DriverInfo:
    return DriverInfo(name="hand", n_joints=2, q_min=-np.ones(2), q_max=np.ones(2), qdot_max=np.ones(2),
                      eMc=np.eye(4), roll_joint=1, s_star=np.array(S_STAR), urdf=urdf, intrinsics=intrinsics,
                      kinematics=kinematics)


def _rec(k: int, t: float, s: Any, *, q: Any = (0.0, 0.0), image: bool = False, corners: Any = None,
         truth: bool = True, valid: bool = True) -> IterationRecord:
    s = np.asarray(s, dtype=np.float64)
    obs = Observation(t=t, q=np.asarray(q, dtype=np.float64), s=s, Z=np.ones(len(s)), cMo=np.eye(4), valid=valid,
                      cMo_true=np.eye(4) if truth else None, fMc_true=FMC if truth else None,
                      fMo_true=FMO if truth else None,
                      image=np.full((16, 16), 100, dtype=np.uint8) if image else None,
                      corners_px=None if corners is None else np.asarray(corners, dtype=np.float64))
    out = ControlOutput(qdot=np.array([0.25, -0.5]), sigma=1, lam=0.5, delta=0.0, err_norm=0.5, err_inf=0.25,
                        cond=2.0, rank=2, tie_break=False)
    return IterationRecord(k=k, obs=obs, eJe=np.ones((6, 2)), out=out, applied=np.array([0.25, -0.5]))


def _cfg(*sets: str) -> Any:
    return load_config(None, ["record.writer=inline", "camera.kind=rendered", "camera.depth=estimated",
                              "record.image_every=1", "target.half_size=0.05", *sets])


def _by_topic(path: Path) -> dict[str, list[tuple[int, dict[str, Any]]]]:
    out: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    with open(path, "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(ch.topic, []).append((m.log_time, json.loads(m.data)))
    return out


def _px(x: float, y: float) -> dict[str, float]:
    return {"x": PX * x + U0, "y": PY * y + V0}


def _trails(ann: dict[str, Any]) -> list[list[dict[str, float]]]:
    return [p["points"] for p in ann["points"] if p["type"] == 3]


# -- the feature trails ----------------------------------------------------------------------------
def test_a_trail_point_per_half_pixel_of_motion_in_x_or_y_and_none_for_a_lost_frame(tmp_path: Path) -> None:
    """Feature 0 moves in x: 0.5 px exactly (a point: the step is >= 0.5 px), then 0.25 px (none);
    feature 1 moves in y only, 0.5 px (a point). A frame with its features lost (NaN) adds nothing."""
    p = tmp_path / "trail.mcap"
    dx, dy = 0.5 / PX, 0.5 / PY  # half a pixel (exact: powers of two)
    base = np.array(S_STAR)
    frames = [base.copy() for _ in range(5)]
    frames[1][0, 0] += dx
    frames[2][0, 0] += dx
    frames[2][1, 1] += dy
    frames[3] = np.full_like(base, np.nan)  # lost: no point, no reset of the trails
    frames[4] = frames[2].copy()
    frames[4][0, 0] += dx / 2  # a quarter pixel more: below the step
    with McapRecorder(p, _cfg(), _info()) as rec:
        for k, s in enumerate(frames):
            rec.iteration(_rec(k, 0.125 * k, s, image=True, corners=[[1.0, 2.0]], valid=k != 3))
    ann = [m for _, m in _by_topic(p)["/camera/annotations"]]
    assert len(ann) == 5
    assert _trails(ann[0]) == []  # one point per feature: no line yet
    f0 = [_px(*S_STAR[0]), _px(S_STAR[0][0] + dx, S_STAR[0][1])]
    assert f0[1]["x"] - f0[0]["x"] == 0.5  # the boundary, exactly
    assert _trails(ann[1]) == [f0]
    f1 = [_px(*S_STAR[1]), _px(S_STAR[1][0], S_STAR[1][1] + dy)]
    assert _trails(ann[2]) == [f0, f1]  # feature 0 did not move 0.5 px again (its last point is at dx)
    assert _trails(ann[3]) == [f0, f1]  # the lost frame
    assert _trails(ann[4]) == [f0, f1]  # a quarter pixel: no point
    cyan = {"r": 0.2, "g": 0.7, "b": 1.0, "a": 0.9}
    assert [(q["outline_color"], q["thickness"]) for q in ann[4]["points"] if q["type"] == 3] == [(cyan, 1.5)] * 2
    # every point of every annotation is a finite pixel (the lost frame drew none)
    for a in ann:
        for q in a["points"]:
            assert all(math.isfinite(v["x"]) and math.isfinite(v["y"]) for v in q["points"])


def test_trails_start_at_the_first_frame_that_sees_the_features(tmp_path: Path) -> None:
    p = tmp_path / "late.mcap"
    dx = 1.0 / PX  # one pixel
    later = np.array(S_STAR)
    later[2, 0] += dx
    with McapRecorder(p, _cfg(), _info()) as rec:
        rec.iteration(_rec(0, 0.0, np.full((4, 2), np.nan), image=True, valid=False))  # nothing seen yet
        rec.iteration(_rec(1, 0.125, S_STAR, image=True))
        rec.iteration(_rec(2, 0.25, later, image=True))
    ann = [m for _, m in _by_topic(p)["/camera/annotations"]]
    assert [_trails(a) for a in ann] == [[], [], [[_px(*S_STAR[2]), _px(S_STAR[2][0] + dx, S_STAR[2][1])]]]


def test_a_frame_without_detected_corners_has_no_texts_and_no_red_points(tmp_path: Path) -> None:
    p = tmp_path / "nocorners.mcap"
    with McapRecorder(p, _cfg(), _info()) as rec:
        rec.iteration(_rec(0, 0.0, S_STAR, image=True, corners=None))
    ((_, ann),) = _by_topic(p)["/camera/annotations"]
    assert ann["texts"] == []
    assert [q["type"] for q in ann["points"]] == [2, 1]  # s*'s square and its points only
    green = {"r": 0.1, "g": 0.9, "b": 0.2, "a": 1.0}
    assert all(q["outline_color"] == green for q in ann["points"])


def test_a_camera_without_intrinsics_logs_its_frames_without_calibration_or_annotations(tmp_path: Path) -> None:
    p = tmp_path / "nointr.mcap"
    with McapRecorder(p, _cfg(), _info(intrinsics=None)) as rec:
        for k in range(4):  # frames at k = 0, 1; then rows without one (the ring's)
            rec.iteration(_rec(k, 0.5 * k, S_STAR, image=k < 2, corners=[[1.0, 2.0]]))
    msgs = _by_topic(p)
    assert [t for t, _ in msgs["/camera/image"]] == [0, 500_000_000]
    assert [m["k"] for _, m in msgs["/spjctl/observation"]] == [0, 1, 2, 3]
    assert "/camera/calibration" not in msgs and "/camera/annotations" not in msgs


# -- frames -----------------------------------------------------------------------------------------
_STD_LUMA = [16, 11, 10, 16, 24, 40, 51, 61, 12, 12, 14, 19, 26, 58, 60, 55, 14, 13, 16, 24, 40, 57, 69, 56,
             14, 17, 22, 29, 51, 87, 80, 62, 18, 22, 37, 56, 68, 109, 103, 77, 24, 35, 55, 64, 81, 104, 113, 92,
             49, 64, 78, 87, 103, 121, 120, 101, 72, 92, 95, 98, 112, 100, 103, 99]  # JPEG Annex K, natural order
_ZIGZAG = [0, 1, 8, 16, 9, 2, 3, 10, 17, 24, 32, 25, 18, 11, 4, 5, 12, 19, 26, 33, 40, 48, 41, 34, 27, 20, 13, 6, 7,
           14, 21, 28, 35, 42, 49, 56, 57, 50, 43, 36, 29, 22, 15, 23, 30, 37, 44, 51, 58, 59, 52, 45, 38, 31, 39,
           46, 53, 60, 61, 54, 47, 55, 62, 63]


def _luma_table(jpg: bytes) -> list[int]:
    i = jpg.index(b"\xff\xdb")  # DQT; an 8-bit table: Pq/Tq byte, then 64 values in zigzag order
    assert jpg[i + 4] == 0
    return list(jpg[i + 5 : i + 69])


def test_frames_are_the_raw_image_as_jpeg_of_quality_85(tmp_path: Path) -> None:
    """The frame decodes back to the raw pixels (nothing burnt in), and its quantization table is the
    standard luminance table scaled for quality 85 (IJG: scale 200 - 2 q = 30 %)."""
    p = tmp_path / "jpeg.mcap"
    with McapRecorder(p, _cfg(), _info()) as rec:
        rec.iteration(_rec(0, 0.25, S_STAR, image=True, corners=[[3.0, 4.0]]))
    ((t, img),) = _by_topic(p)["/camera/image"]
    assert t == 250_000_000 and img["timestamp"] == {"sec": 0, "nsec": 250_000_000}
    import base64

    jpg = base64.b64decode(img["data"])
    gray = cv2.imdecode(np.frombuffer(jpg, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    assert gray.shape == (16, 16) and (gray == 100).all()  # a flat frame decodes exactly, no corner drawn
    want = [max(1, min(255, (_STD_LUMA[z] * 30 + 50) // 100)) for z in _ZIGZAG]
    assert _luma_table(jpg) == want and want[0] == 5


def test_image_records_a_frame_outside_an_iteration(tmp_path: Path) -> None:
    p = tmp_path / "image.mcap"
    frame = np.zeros((8, 8), dtype=np.uint8)
    frame[:, 4:] = 200
    with McapRecorder(p, _cfg(), _info()) as rec:
        rec.image(0.75, frame)
    ((t, img),) = _by_topic(p)["/camera/image"]
    assert t == 750_000_000 and img["timestamp"] == {"sec": 0, "nsec": 750_000_000}
    assert img["frame_id"] == "camera" and img["format"] == "jpeg"
    import base64

    got = cv2.imdecode(np.frombuffer(base64.b64decode(img["data"]), dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    assert got.shape == (8, 8) and np.abs(got.astype(int) - frame).max() <= 8  # JPEG's loss, a sharp edge


# -- the 3D view ------------------------------------------------------------------------------------
def test_a_real_arm_without_ground_truth_has_no_target(tmp_path: Path) -> None:
    """No fMo_true (a real arm): the arm is drawn, no target transform, no target scene."""
    p = tmp_path / "real.mcap"
    with McapRecorder(p, _cfg(), _info()) as rec:
        rec.iteration(_rec(0, 0.0, S_STAR, q=(math.pi / 2, 0.0), truth=False))
        rec.iteration(_rec(1, 0.5, S_STAR, truth=False))
    msgs = _by_topic(p)
    assert "/target/scene" not in msgs
    frames = [[(x["parent_frame_id"], x["child_frame_id"]) for x in m["transforms"]] for _, m in msgs["/tf"]]
    assert frames == [[("world", "base_link"), ("base_link", "link1"), ("link1", "camera")]] * 2
    (_, m0), _ = msgs["/tf"]
    j1 = m0["transforms"][1]  # q1 = pi/2 about z after the origin (0, 0, 0.5)
    assert j1["translation"] == {"x": 0.0, "y": 0.0, "z": 0.5}
    s45 = math.sqrt(0.5)
    assert j1["rotation"] == pytest.approx({"x": 0.0, "y": 0.0, "z": s45, "w": s45}, abs=1e-15)


def test_the_arm_is_drawn_on_a_frame_that_lost_its_features_but_not_at_an_unknown_q(tmp_path: Path) -> None:
    p = tmp_path / "lost.mcap"
    with McapRecorder(p, _cfg("record.image_every=0"), _info()) as rec:
        rec.iteration(_rec(0, 0.0, S_STAR))
        rec.iteration(_rec(1, 0.25, np.full((4, 2), np.nan), q=(0.0, math.pi), valid=False))  # features lost
        rec.iteration(_rec(2, 0.5, S_STAR, q=(math.nan, 0.0)))  # no joint reading: no arm to draw
    tf = _by_topic(p)["/tf"]
    assert [t for t, _ in tf] == [0, 250_000_000]
    _, m1 = tf[1]
    j2 = m1["transforms"][2]  # q2 = pi about x: (sin pi/2, 0, 0, cos pi/2)
    assert (j2["parent_frame_id"], j2["child_frame_id"]) == ("link1", "camera")
    assert j2["rotation"] == pytest.approx({"x": 1.0, "y": 0.0, "z": 0.0, "w": 0.0}, abs=1e-15)


def test_every_tf_message_carries_the_whole_target_transform(tmp_path: Path) -> None:
    """The target is sent once by the loop (it does not move); every /tf message repeats it whole
    (a viewer that seeks finds it anywhere), stamped with that message's time."""
    p = tmp_path / "target.mcap"
    with McapRecorder(p, _cfg("record.image_every=0"), _info()) as rec:
        for k in range(3):
            rec.iteration(_rec(k, 0.25 * k, S_STAR))
    for i, (t, m) in enumerate(_by_topic(p)["/tf"]):
        assert t == 250_000_000 * i
        assert m["transforms"][-1] == {
            "timestamp": {"sec": 0, "nsec": 250_000_000 * i}, "parent_frame_id": "world", "child_frame_id": "target",
            "translation": {"x": 0.5, "y": 0.25, "z": 2.0}, "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def test_without_a_urdf_the_target_is_a_child_of_the_world(tmp_path: Path) -> None:
    p = tmp_path / "plain.mcap"
    with McapRecorder(p, _cfg("record.image_every=0"), _info(urdf=None)) as rec:
        rec.iteration(_rec(0, 0.0, S_STAR))
    ((_, m),) = _by_topic(p)["/tf"]
    assert [(x["parent_frame_id"], x["child_frame_id"]) for x in m["transforms"]] == [
        ("world", "camera"), ("world", "target")]
    assert m["transforms"][1]["translation"] == {"x": 0.5, "y": 0.25, "z": 2.0}
    assert m["transforms"][1]["rotation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


# -- channels, chunks, files ------------------------------------------------------------------------
def test_every_channel_once_with_its_json_schema(tmp_path: Path) -> None:
    p = tmp_path / "channels.mcap"
    with McapRecorder(p, _cfg(), _info()) as rec:
        for k in range(3):
            rec.iteration(_rec(k, 0.25 * k, S_STAR, image=True, corners=[[1.0, 2.0]]))
        rec.event(0.5, "end", {"reason": "converged"})
    with open(p, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    topics = [c.topic for c in summary.channels.values()]
    assert sorted(topics) == sorted(set(topics)) == sorted(SCHEMAS)  # one channel per topic, all of them here
    for ch in summary.channels.values():
        sch = summary.schemas[ch.schema_id]
        name, schema = SCHEMAS[ch.topic]
        assert (ch.message_encoding, sch.encoding, sch.name) == ("json", "jsonschema", name), ch.topic
        assert json.loads(sch.data) == schema, ch.topic
    assert summary.statistics is not None and summary.statistics.channel_count == len(SCHEMAS)


def test_two_logs_open_at_once_each_get_their_own_messages(tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    cfg = _cfg("record.image_every=0")
    with McapRecorder(a, cfg, _info()) as ra, McapRecorder(b, cfg, _info()) as rb:
        for k in range(4):
            ra.iteration(_rec(k, 0.25 * k, S_STAR))
            rb.iteration(_rec(100 + k, 0.25 * k, S_STAR))
        ra.event(1.0, "end", {"reason": "a"})
        rb.event(1.0, "end", {"reason": "b"})
    for path, k0, reason in ((a, 0, "a"), (b, 100, "b")):
        msgs = _by_topic(path)
        assert [m["k"] for _, m in msgs["/spjctl/observation"]] == [k0 + i for i in range(4)]
        assert [m["data"]["reason"] for _, m in msgs["/spjctl/events"]] == [reason]
        assert len(msgs["/tf"]) == 4 and len(msgs["/robot_description"]) == 1


def _chunks(p: Path) -> list[Chunk]:
    with open(p, "rb") as f:
        return [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]


def test_chunks_close_every_half_flush_period_of_run_time_and_are_zstd(tmp_path: Path) -> None:
    """record.flush_period_s = 100 s: the inline writer closes the chunk when the run's time has
    passed half of it (50 s, >=) since the last time it did. Rows every 10 s: after t = 50 and
    t = 100, then the rest at close. (The wall clock's own half period is never reached here.)"""
    p = tmp_path / "flush.mcap"
    with McapRecorder(p, _cfg("record.image_every=0", "record.flush_period_s=100"), _info()) as rec:
        for k in range(13):
            rec.iteration(_rec(k, 10.0 * k, S_STAR))
    s = 1_000_000_000
    got = [(c.message_start_time, c.message_end_time) for c in _chunks(p)]
    assert got == [(0, 50 * s), (60 * s, 100 * s), (110 * s, 120 * s)]
    assert {c.compression for c in _chunks(p)} == {"zstd"}


def test_open_log_names_the_folder_or_file_it_cannot_create(tmp_path: Path) -> None:
    from spjctl.record.recorder import LogCreateError, open_log

    (tmp_path / "file").write_bytes(b"")
    with pytest.raises(LogCreateError) as e:
        open_log(tmp_path / "file" / "sub" / "run.mcap")
    assert str(e.value) == f"{tmp_path / 'file' / 'sub'}: cannot create the log folder: Not a directory"
    (tmp_path / "dir.mcap").mkdir()
    with pytest.raises(LogCreateError) as e:
        open_log(tmp_path / "dir.mcap", overwrite=True)
    assert str(e.value) == f"{tmp_path / 'dir.mcap'}: cannot create the log: Is a directory"


def test_a_new_log_is_readable_by_all_and_writable_by_its_owner(tmp_path: Path) -> None:
    from spjctl.record.recorder import open_log

    old = os.umask(0o022)
    try:
        fd, p = open_log(tmp_path / "mode.mcap")
        os.close(fd)
    finally:
        os.umask(old)
    assert stat.S_IMODE(p.stat().st_mode) == 0o644


# -- rows the ring does not carry -----------------------------------------------------------------
def test_a_float32_array_with_a_nan_is_left_out_and_finite_ones_logged(tmp_path: Path) -> None:
    """Another dtype goes the slow way as itself: its non-finite values are left out (unset) as a
    float64 array's are, never written as JSON null."""
    p = tmp_path / "f32.mcap"
    with McapRecorder(p, _cfg("record.image_every=0"), _info(urdf=None)) as rec:
        r0 = _rec(0, 0.0, S_STAR)
        r0.obs.Z = np.array([1.5, np.nan, 2.0, 2.5], dtype=np.float32)
        rec.iteration(r0)
        r1 = _rec(1, 0.5, S_STAR)
        r1.obs.Z = np.array([1.5, 1.75, 2.0, 2.5], dtype=np.float32)
        rec.iteration(r1)
    (_, o0), (_, o1) = _by_topic(p)["/spjctl/observation"]
    assert "Z" not in o0 and o0["unset"] == ["Z"] and o0["s"] == [v for xy in S_STAR for v in xy]
    assert o1["Z"] == [1.5, 1.75, 2.0, 2.5] and "unset" not in o1
    assert None not in o0.values() and None not in o1.values()  # (a NaN written by JSON would read as null)


def test_reasons_after_rows_the_ring_cannot_carry_keep_their_names(tmp_path: Path) -> None:
    """Rows of another dtype (the slow way) between rows through the ring: the reason strings of
    the ring's rows, told to the writer by id, still decode to their names."""
    p = tmp_path / "reasons.mcap"
    with McapRecorder(p, _cfg("record.image_every=0"), _info(urdf=None)) as rec:
        for k, (dtype, reason) in enumerate([(np.float32, ""), (np.float32, ""), (np.float64, "occluded"),
                                             (np.float32, "occluded"), (np.float64, "lost"), (np.float64, "")]):
            r = _rec(k, 0.125 * k, S_STAR, valid=not reason)
            r.obs.reason = reason
            r.obs.Z = r.obs.Z.astype(dtype)
            rec.iteration(r)
    obs = [m for _, m in _by_topic(p)["/spjctl/observation"]]
    assert [(o["k"], o["reason"], o["valid"]) for o in obs] == [
        (0, "", True), (1, "", True), (2, "occluded", False), (3, "occluded", False), (4, "lost", False),
        (5, "", True)]


def test_empty_arrays_are_logged_empty(tmp_path: Path) -> None:
    """A camera that sees no feature (s and Z of size 0): the row goes the slow way and its arrays
    are [] in the message, not absent."""
    p = tmp_path / "empty.mcap"
    with McapRecorder(p, _cfg("record.image_every=0"), _info(urdf=None)) as rec:
        r = _rec(0, 0.0, np.zeros((0, 2)), valid=False)
        rec.iteration(r)
    ((_, o),) = _by_topic(p)["/spjctl/observation"]
    assert o["s"] == [] and o["Z"] == [] and o["q"] == [0.0, 0.0] and "unset" not in o


def test_packed_rows_unpack_to_the_same_arrays_whatever_their_mix() -> None:
    """The slow path's batch (the writer process's wire format): rows with absent, empty, float64
    and other-dtype arrays, in any mix, come back as they went, row by row."""
    from spjctl.record.writer import N_ARRAYS, _pack, _unpack

    def row(i: int, none_at: int) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
        arrays: list[Any] = [np.arange(float(j + i + 1)) for j in range(N_ARRAYS)]
        arrays[none_at] = None
        arrays[(none_at + 1) % N_ARRAYS] = np.zeros(0)
        arrays[(none_at + 2) % N_ARRAYS] = np.array([i, 2 * i], dtype=np.int32)
        return (i, float(i), True, "", None, None), tuple(arrays)

    rows = [row(0, 3), row(1, 7), row(2, 0), row(3, 9)]
    back = list(_unpack(*_pack(rows)))
    assert [h for h, _ in back] == [h for h, _ in rows]
    for (_, want), (_, got) in zip(rows, back, strict=True):
        assert len(got) == N_ARRAYS
        for w, g in zip(want, got, strict=True):
            if w is None:
                assert g is None
            else:
                assert g is not None and g.dtype == w.dtype and g.tolist() == w.tolist()


# -- metadata ---------------------------------------------------------------------------------------
def test_the_arm_model_is_in_the_driver_metadata(tmp_path: Path) -> None:
    from spjctl.kinematics import DHChain, DHRow

    chain = DHChain((DHRow(0.5, 0.25, math.pi / 2, 0.0, 1.0), DHRow(0.125, 0.0, 0.0, math.pi, -1.0)))
    p = tmp_path / "chain.mcap"
    with McapRecorder(p, _cfg("record.image_every=0"), _info(kinematics=chain)):
        pass
    with open(p, "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    got = json.loads(meta["driver_info"]["kinematics"])
    assert got["rows"] == [[0.5, 0.25, math.pi / 2, 0.0, 1.0], [0.125, 0.0, 0.0, math.pi, -1.0]]
    assert got["base"] == np.eye(4).ravel().tolist() and got["tool"] == np.eye(4).ravel().tolist()


def test_versions_say_unknown_for_a_package_that_is_not_installed(monkeypatch: pytest.MonkeyPatch) -> None:
    from importlib.metadata import PackageNotFoundError

    from spjctl.record import schemas

    real = schemas.version

    def version(pkg: str) -> str:
        if pkg == "pybullet":
            raise PackageNotFoundError(pkg)
        return real(pkg)

    monkeypatch.setattr(schemas, "version", version)
    v = schemas.versions()
    assert v["pybullet"] == "unknown" and v["mcap"] == real("mcap")


def test_without_a_flush_chunks_close_at_256_kib_of_messages(tmp_path: Path) -> None:
    """A chunk is what a damaged byte loses and what the writer holds in memory: 256 KiB of
    messages (uncompressed) at most, plus the message that crossed it."""
    p = tmp_path / "big.mcap"
    with McapRecorder(p, _cfg("record.image_every=0", "record.flush_period_s=100"), _info()) as rec:
        for k in range(600):  # ~1.3 KB of messages each, one run time: no periodic flush
            rec.iteration(_rec(k, 0.0, S_STAR))
    chunks = _chunks(p)
    assert len(chunks) >= 3
    for c in chunks[:-1]:
        assert 256 * 1024 <= c.uncompressed_size < 256 * 1024 + 2048
    assert all(c.compression == "zstd" and len(c.data) < c.uncompressed_size / 4 for c in chunks)
    with open(p, "rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages(topics=["/spjctl/observation"])) == 600


def test_a_frame_the_jpeg_encoder_refuses_is_left_out(tmp_path: Path) -> None:
    """JPEG has at most 65,500 pixels a side: such a frame is not logged (no empty image), the
    iteration's other messages are, and the next frame is."""
    p = tmp_path / "tall.mcap"
    with McapRecorder(p, _cfg(), _info()) as rec:
        r = _rec(0, 0.0, S_STAR, image=True, corners=[[1.0, 2.0]])
        r.obs.image = np.zeros((70_000, 1), dtype=np.uint8)
        rec.iteration(r)
        rec.image(0.25, np.zeros((70_000, 1), dtype=np.uint8))
        rec.iteration(_rec(1, 0.5, S_STAR, image=True, corners=[[1.0, 2.0]]))
    msgs = _by_topic(p)
    assert [t for t, _ in msgs["/camera/image"]] == [500_000_000]
    assert [m["k"] for _, m in msgs["/spjctl/observation"]] == [0, 1]
    assert [t for t, _ in msgs["/camera/annotations"]] == [500_000_000]


def _rot(axis: Any, angle: float) -> np.ndarray:
    """Rodrigues' rotation matrix (the test's own)."""
    x, y, z = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * k @ k


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    return _rot((0, 0, 1), y) @ _rot((0, 1, 0), p) @ _rot((1, 0, 0), r)  # URDF: Rz(yaw) Ry(pitch) Rx(roll)


def _quat_matrix(r: dict[str, float]) -> np.ndarray:
    x, y, z, w = r["x"], r["y"], r["z"], r["w"]
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


TILTED = """<robot name="tilted">
  <link name="base_link"/><link name="link1"/><link name="camera"/>
  <joint name="j1" type="revolute"><parent link="base_link"/><child link="link1"/>
    <origin xyz="0.1 0.2 0.5" rpy="0.3 -0.4 0.5"/><axis xyz="1 2 3"/></joint>
  <joint name="j2" type="continuous"><parent link="link1"/><child link="camera"/>
    <origin xyz="0.25 0 0" rpy="-0.7 0.2 1.1"/><axis xyz="0 -1 0.5"/></joint>
</robot>"""


def test_a_block_of_rows_draws_every_link_as_origin_then_its_turn_about_its_axis(tmp_path: Path) -> None:
    """30 iterations through the ring, encoded as one block (no check in between: one flush period
    of run time is never reached), each link's rotation against R(origin rpy) R(axis, q), and the
    target's transform on each message."""
    p = tmp_path / "tilted.mcap"
    qs = [(0.1 * k - 1.2, 2.5 - 0.17 * k) for k in range(30)]
    with McapRecorder(p, _cfg("record.image_every=0"), _info(urdf=TILTED)) as rec:
        for k, q in enumerate(qs):
            rec.iteration(_rec(k, 0.01 * k, S_STAR, q=q))
    tf = _by_topic(p)["/tf"]
    assert len(tf) == 30
    origins = [((0.3, -0.4, 0.5), (1, 2, 3), {"x": 0.1, "y": 0.2, "z": 0.5}),
               ((-0.7, 0.2, 1.1), (0, -1, 0.5), {"x": 0.25, "y": 0.0, "z": 0.0})]
    for k, (t, m) in enumerate(tf):
        assert t == round(0.01 * k * 1e9)
        names = [(x["parent_frame_id"], x["child_frame_id"]) for x in m["transforms"]]
        assert names == [("world", "base_link"), ("base_link", "link1"), ("link1", "camera"), ("world", "target")]
        for j, (rpy, axis, xyz) in enumerate(origins):
            link = m["transforms"][1 + j]
            assert link["translation"] == pytest.approx(xyz, abs=1e-15)
            want = _rpy(*rpy) @ _rot(axis, qs[k][j])
            assert np.abs(_quat_matrix(link["rotation"]) - want).max() < 1e-12, (k, j)
            assert link["timestamp"] == {"sec": 0, "nsec": round(0.01 * k * 1e9)}
        assert m["transforms"][3]["translation"] == {"x": 0.5, "y": 0.25, "z": 2.0}
