"""What Foxglove's panels are given (issue 11.3): the arm's URDF and link transforms, the
camera's calibration and image annotations, the events as log lines, wall-clock log times.

Read back with the official ``mcap`` reader and checked against the float64 models in
``drivers.models`` (independent of the URDF text the writer parses) and hand-derived pixels.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import cv2
import numpy as np
import orjson
import pytest
from mcap.reader import make_reader

from drivers.models import get_model
from spjctl.config import load_config
from spjctl.episode import run_episode
from spjctl.record import T_ANNOT, T_CALIB, T_EVENT, T_IMAGE, T_LOG, T_OBS, T_SCENE, T_TF, T_URDF


def _run(tmp_path: Path, name: str, *sets: str) -> Path:
    cfg = load_config(None, [f"record.path={tmp_path / name}", *sets])
    _, path = run_episode(cfg)
    assert path is not None
    return path


def _messages(path: Path) -> dict[str, list[tuple[int, dict]]]:
    out: dict[str, list[tuple[int, dict]]] = {}
    with open(path, "rb") as f:
        for _, ch, msg in make_reader(f).iter_messages(log_time_order=True):
            out.setdefault(ch.topic, []).append((msg.log_time, orjson.loads(msg.data)))
    return out


def _matrix(tf: dict) -> np.ndarray:
    x, y, z, w = (tf["rotation"][k] for k in "xyzw")
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = [tf["translation"][k] for k in "xyz"]
    return M


def _compose(tfs: list[dict], frame: str) -> np.ndarray:
    """world -> frame through the tree of one FrameTransforms message."""
    parent = {t["child_frame_id"]: t for t in tfs}
    M = np.eye(4)
    while frame != "world":
        t = parent[frame]
        M = _matrix(t) @ M
        frame = t["parent_frame_id"]
    return M


@pytest.mark.parametrize(("driver", "model"), [("sim", "viper850"), ("gen3-sim", "gen3")])
def test_link_transforms_reproduce_the_models_forward_kinematics(tmp_path: Path, driver: str, model: str) -> None:
    """DH (Viper850) and published-joint (Gen3) chains: world -> ee and world -> camera composed
    from every /tf message equal the float64 model's fMe(q) and fMe(q) eMc within 1e-9."""
    log = _run(tmp_path, f"{model}.mcap", f"driver={driver}", "loop.max_iterations=40")
    msgs = _messages(log)
    m = get_model(model)
    obs, tfs = msgs[T_OBS], msgs[T_TF]
    assert len(tfs) == len(obs) == 40
    urdf = msgs[T_URDF]
    assert len(urdf) == 1 and urdf[0][1]["data"].startswith("<?xml") and f'<robot name="{model}"' in urdf[0][1]["data"]
    links = {f"link_{i + 1}" for i in range(m.n)} | {"base_link", "ee", "camera", "target"}
    worst = 0.0
    for (t_obs, o), (t_tf, tf) in zip(obs, tfs, strict=True):
        assert t_obs == t_tf
        assert links <= {t["child_frame_id"] for t in tf["transforms"]}
        q = np.array(o["q"])
        fMe = m.chain.fMe(q)
        worst = max(worst, np.abs(_compose(tf["transforms"], "ee") - fMe).max())
        worst = max(worst, np.abs(_compose(tf["transforms"], "camera") - fMe @ m.eMc).max())
        # the camera frame sees the target where the observation's ground truth says
        cMo = np.linalg.inv(_compose(tf["transforms"], "camera")) @ _compose(tf["transforms"], "target")
        np.testing.assert_allclose(cMo, np.array(o["cMo_true"]).reshape(4, 4), atol=1e-9)
    assert worst < 1e-9, worst
    assert not (set(msgs) & {T_IMAGE, T_ANNOT})  # the analytic camera renders no frame


def test_rendered_camera_publishes_calibration_annotations_and_raw_frames(tmp_path: Path) -> None:
    log = _run(
        tmp_path, "r.mcap", "camera.kind=rendered", "loop.max_iterations=9", "record.image_every=4",
        "camera.width=320", "camera.height=240",
    )
    msgs = _messages(log)
    cal = msgs[T_CALIB][-1][1]
    images, annots, obs = msgs[T_IMAGE], msgs[T_ANNOT], msgs[T_OBS]
    assert len(images) == len(annots) == 3  # k = 0, 4, 8
    px, py, u0, v0 = cal["K"][0], cal["K"][4], cal["K"][2], cal["K"][5]
    assert (cal["width"], cal["height"], cal["frame_id"]) == (320, 240, "camera")
    cfg = load_config(None, [])
    h, zs = cfg.target.half_size, cfg.target.desired_depth
    # s* by hand: the square's corners (-h,-h), (h,-h), (h,h), (-h,h) at depth Z*
    want = [(px * sx * h / zs + u0, py * sy * h / zs + v0) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    for (t_img, img), (t_a, a) in zip(images, annots, strict=True):
        assert t_img == t_a and img["timestamp"] == a["timestamp"]
        kinds = [p["type"] for p in a["points"]]
        desired = next(p for p in a["points"] if p["type"] == 2)
        np.testing.assert_allclose([(p["x"], p["y"]) for p in desired["points"]], want, atol=1e-9)
        corners = [p for p in a["points"] if p["type"] == 1 and p["outline_color"]["r"] == 1.0]
        assert len(corners) == 1 and len(corners[0]["points"]) == 4 and [t["text"] for t in a["texts"]] == list("0123")
        # the trail ends where the features are at this frame: s of the same iteration, in pixels
        o = next(o for t, o in obs if t == t_a)
        s_px = [(px * x + u0, py * y + v0) for x, y in np.array(o["s"]).reshape(-1, 2)]
        if 3 in kinds:
            ends = [(p["points"][-1]["x"], p["points"][-1]["y"]) for p in a["points"] if p["type"] == 3]
            assert max(math.dist(e, s) for e, s in zip(ends, s_px, strict=True)) < 0.5 + 1e-9
        # detected corners lie on the features the controller used (analytic = detected here)
        c = np.array([(p["x"], p["y"]) for p in corners[0]["points"]])
        assert np.abs(c - np.array(s_px)).max() < 2.0
        # the frame is the raw grey render: one channel, nothing drawn in colour
        import base64

        jpg = np.frombuffer(base64.b64decode(img["data"]), np.uint8)
        assert cv2.imdecode(jpg, cv2.IMREAD_UNCHANGED).ndim == 2


def test_events_are_log_lines_too_and_the_target_is_drawn(tmp_path: Path) -> None:
    msgs = _messages(_run(tmp_path, "d.mcap"))
    events, logs = msgs[T_EVENT], msgs[T_LOG]
    assert [t for t, _ in events] == [t for t, _ in logs]
    assert [line["message"].split()[0].rstrip(":") for _, line in logs] == [e["kind"] for _, e in events]
    assert logs[0][1]["message"].startswith("mode_switch at k=")
    assert logs[-1][1]["message"].startswith("end: converged") and logs[-1][1]["level"] == 2
    (_t_scene, scene), = msgs[T_SCENE]
    cube = scene["entities"][0]["cubes"][0]
    assert scene["entities"][0]["frame_id"] == "target"
    assert cube["size"]["x"] == 2 * load_config(None, []).target.half_size
    assert msgs[T_OBS][0][0] == 0  # a simulation keeps run time: the log starts at t = 0


def test_a_real_time_run_logs_wall_clock_times(tmp_path: Path) -> None:
    before = time.time_ns()
    log = _run(tmp_path, "rt.mcap", "loop.realtime=true", "loop.dt=0.01", "loop.max_iterations=5")
    after = time.time_ns()
    msgs = _messages(log)
    times = [t for t, _ in msgs[T_OBS]]
    assert before <= times[0] and times[-1] <= after
    # every message, the events before the first iteration too
    assert all(before <= t <= after for topic in msgs.values() for t, _ in topic)
    # log time - run time is one offset for every message; the messages keep run time t
    offsets = {t - round(o["t"] * 1e9) for t, o in msgs[T_OBS]}
    assert len(offsets) == 1
    tf_stamp = msgs[T_TF][0][1]["transforms"][0]["timestamp"]
    assert tf_stamp["sec"] * 10**9 + tf_stamp["nsec"] == times[0]
