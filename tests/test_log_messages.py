"""What a reader of a log sees, message by message, from hand-made iterations (the inline writer,
read back with the official ``mcap`` reader): every value below is derived by hand from the
records written (times in ns as sec/nsec, link transforms of a two-joint URDF at known q,
the camera's K and P, s* in pixels, the target's square, the events' log lines and levels).
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pytest
from mcap.reader import make_reader

from spjctl.config import load_config
from spjctl.controller import ControlOutput
from spjctl.driver import DriverInfo, Observation
from spjctl.record import McapRecorder, read_log
from spjctl.sink import IterationRecord

S45 = math.sin(math.pi / 4)  # = cos(pi/4): the quaternion of a quarter turn
URDF = """<robot name="two">
  <link name="base_link"/><link name="link1"/><link name="link2"/><link name="camera"/>
  <joint name="j1" type="revolute"><parent link="base_link"/><child link="link1"/>
    <origin xyz="0 0 0.5"/><axis xyz="0 0 2"/></joint>
  <joint name="j2" type="continuous"><parent link="link1"/><child link="link2"/>
    <origin xyz="0.25 0 0" rpy="1.5707963267948966 0 0"/></joint>
  <joint name="cam" type="fixed"><parent link="link2"/><child link="camera"/>
    <origin xyz="0.1 0 0" rpy="0 0 1.5707963267948966"/></joint>
</robot>"""
S_STAR = [[0.1, 0.2], [-0.1, 0.2], [-0.1, -0.2], [0.1, -0.2]]


def _info(urdf: str | None = URDF, intrinsics: Any = (800.0, 810.0, 320.0, 240.0, 640, 480)) -> DriverInfo:
    return DriverInfo(name="two", n_joints=2, q_min=np.array([-1.0, -np.inf]), q_max=np.array([1.0, np.inf]),
                      qdot_max=np.array([0.5, 0.5]), eMc=np.eye(4), roll_joint=1, s_star=np.array(S_STAR),
                      feature_noise=0.002, urdf=urdf, intrinsics=intrinsics, injected={"depth_scale": 1.1})


FMO = np.array([[1.0, 0, 0, 0.5], [0, 0, -1, 0.25], [0, 1, 0, 2.0], [0, 0, 0, 1]])  # a quarter turn about x
FMC = np.array([[0.0, -1, 0, 1.0], [1, 0, 0, 2.0], [0, 0, 1, 3.0], [0, 0, 0, 1]])  # a quarter turn about z


def _step(k: int, t: float, s: list[list[float]], image: bool = False, held: bool = False) -> IterationRecord:
    obs = Observation(t=t, q=np.array([math.pi / 2, math.pi]), s=np.array(s), Z=np.ones(4), cMo=np.eye(4),
                      cMo_true=np.eye(4), fMc_true=FMC, fMo_true=FMO,
                      image=np.full((16, 16), 128, dtype=np.uint8) if image else None,
                      corners_px=np.array([[10.0, 20.0], [30.0, 40.0]]) if image else None)
    out = None if held else ControlOutput(qdot=np.array([0.25, -0.5]), sigma=1, lam=0.5, delta=-math.pi / 4,
                                          err_norm=0.125, err_inf=0.0625, cond=2.0, rank=2, tie_break=False)
    return IterationRecord(k=k, obs=obs, eJe=None if held else np.ones((6, 2)), out=out,
                           applied=np.array([0.0, 0.0]) if held else np.array([0.25, -0.5]))


def _by_topic(path: Path) -> dict[str, list[tuple[int, dict[str, Any]]]]:
    out: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    with open(path, "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(ch.topic, []).append((m.log_time, json.loads(m.data)))
    return out


@pytest.fixture
def viewer_log(tmp_path: Path) -> Path:
    # Recorded for each test (~20 ms): mutmut maps each mutant to the tests that ran its code, and a
    # module fixture's run would be counted for the first test only.
    p = tmp_path / "view.mcap"
    cfg = load_config(None, ["record.writer=inline", "camera.kind=rendered", "camera.depth=estimated",
                             "record.image_every=1", "target.half_size=0.05"])
    with McapRecorder(p, cfg, _info()) as rec:
        rec.iteration(_step(0, 1.5, [[0.1, 0.1], [0.2, 0.2], [0.3, 0.3], [0.4, 0.4]], image=True))
        rec.iteration(_step(1, 1.54, [[0.1, 0.1], [0.2, 0.2], [0.3, 0.3], [0.4, 0.4]], held=True))
        rec.iteration(_step(2, 2.000000001, [[0.2, 0.1], [0.2, 0.2], [0.3, 0.3], [0.4, 0.4]], image=True))
        rec.event(2.0, "mode_switch", {"k": 2, "from": 2, "to": 1})
        rec.event(2.0, "timing", {"p50_ms": 1.5})
        rec.event(2.0, "safety_stop", {"reason": "deadline", "detail": "late"})
        rec.event(2.0, "safety_stop", {"reason": "converged", "detail": "done"})
        rec.event(2.0, "end", {"reason": "budget", "detail": "3 iterations"})
        rec.event(2.0, "safety_stop", {"reason": "settled"})
        rec.event(2.0, "end", {"reason": "settled", "detail": ""})
        rec.event(2.0, "end", {"reason": "converged"})
        rec.event(2.0, "end", {})
        rec.event(2.0, "mode_switch", {})
    return p


def test_stamps_are_the_log_time_in_sec_and_nsec(viewer_log: Path) -> None:
    msgs = _by_topic(viewer_log)
    tf = msgs["/tf"]
    assert [t for t, _ in tf] == [1_500_000_000, 1_540_000_000, 2_000_000_001]
    assert [m["transforms"][0]["timestamp"] for _, m in tf] == [
        {"sec": 1, "nsec": 500_000_000}, {"sec": 1, "nsec": 540_000_000}, {"sec": 2, "nsec": 1}]
    (t_img, img), _ = msgs["/camera/image"]
    assert t_img == 1_500_000_000 and img["timestamp"] == {"sec": 1, "nsec": 500_000_000}
    assert img["frame_id"] == "camera" and img["format"] == "jpeg"


def test_the_arm_is_drawn_link_by_link_at_q(viewer_log: Path) -> None:
    _, m = _by_topic(viewer_log)["/tf"][0]
    tfs = {(x["parent_frame_id"], x["child_frame_id"]): x for x in m["transforms"]}
    assert list(tfs) == [("world", "base_link"), ("base_link", "link1"), ("link1", "link2"), ("link2", "camera"),
                         ("world", "target")]
    ident = tfs[("world", "base_link")]
    assert ident["translation"] == {"x": 0.0, "y": 0.0, "z": 0.0}
    assert ident["rotation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}

    def close(got: dict[str, float], want: dict[str, float]) -> None:
        assert set(got) == set(want)
        for key in want:
            assert got[key] == pytest.approx(want[key], abs=1e-15), key

    # j1: origin (0, 0, 0.5), then q1 = pi/2 about its (normalized) axis z: (0, 0, sin 45, cos 45)
    j1 = tfs[("base_link", "link1")]
    assert j1["translation"] == {"x": 0.0, "y": 0.0, "z": 0.5}
    close(j1["rotation"], {"x": 0.0, "y": 0.0, "z": S45, "w": S45})
    # j2: origin rpy roll pi/2, then q2 = pi about the default axis x: a half turn more, 3/4 turn about x
    j2 = tfs[("link1", "link2")]
    assert j2["translation"] == {"x": 0.25, "y": 0.0, "z": 0.0}
    close(j2["rotation"], {"x": math.sin(3 * math.pi / 4), "y": 0.0, "z": 0.0, "w": math.cos(3 * math.pi / 4)})
    # fixed: its origin only, yaw pi/2
    cam = tfs[("link2", "camera")]
    assert cam["translation"] == {"x": 0.1, "y": 0.0, "z": 0.0}
    close(cam["rotation"], {"x": 0.0, "y": 0.0, "z": S45, "w": S45})
    # the target from fMo_true: its translation column and a quarter turn about x
    tgt = tfs[("world", "target")]
    assert tgt["translation"] == {"x": 0.5, "y": 0.25, "z": 2.0}
    close(tgt["rotation"], {"x": S45, "y": 0.0, "z": 0.0, "w": S45})
    # every iteration carries the target's (unchanged) transform, for a viewer that seeks
    for _, later in _by_topic(viewer_log)["/tf"][1:]:
        assert later["transforms"][-1]["child_frame_id"] == "target"
        assert later["transforms"][-1]["translation"] == {"x": 0.5, "y": 0.25, "z": 2.0}


def test_the_camera_calibration(viewer_log: Path) -> None:
    cal = _by_topic(viewer_log)["/camera/calibration"]
    # once at the first iteration (the frustum), then with each frame
    assert [t for t, _ in cal] == [1_500_000_000, 1_500_000_000, 2_000_000_001]
    _, c = cal[0]
    assert c == {
        "timestamp": {"sec": 1, "nsec": 500_000_000}, "frame_id": "camera", "width": 640, "height": 480,
        "distortion_model": "plumb_bob", "D": [0.0] * 5,
        "K": [800.0, 0.0, 320.0, 0.0, 810.0, 240.0, 0.0, 0.0, 1.0],
        "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "P": [800.0, 0.0, 320.0, 0.0, 0.0, 810.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0],
    }


def test_the_annotations_s_star_corners_and_trails_in_pixels(viewer_log: Path) -> None:
    ann = _by_topic(viewer_log)["/camera/annotations"]
    assert [t for t, _ in ann] == [1_500_000_000, 2_000_000_001]
    _, first = ann[0]
    red, green, cyan = ({"r": 1.0, "g": 0.15, "b": 0.15, "a": 1.0}, {"r": 0.1, "g": 0.9, "b": 0.2, "a": 1.0},
                        {"r": 0.2, "g": 0.7, "b": 1.0, "a": 0.9})
    # s* at u = px x + u0, v = py y + v0
    s_star_px = [{"x": 800 * x + 320, "y": 810 * y + 240} for x, y in S_STAR]
    kinds = [(p["type"], p["outline_color"], p["thickness"]) for p in first["points"]]
    assert kinds == [(2, green, 1.5), (1, green, 6.0), (1, red, 8.0)]  # no trail yet: one point per feature
    for p in first["points"][:2]:
        assert p["points"] == [{"x": pytest.approx(q["x"], abs=1e-12), "y": pytest.approx(q["y"], abs=1e-12)}
                               for q in s_star_px]
    assert first["points"][2]["points"] == [{"x": 10.0, "y": 20.0}, {"x": 30.0, "y": 40.0}]
    assert [(t["text"], t["position"]) for t in first["texts"]] == [("0", {"x": 16.0, "y": 14.0}),
                                                                     ("1", {"x": 36.0, "y": 34.0})]
    clear = {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.0}
    assert all(t["text_color"] == red and t["font_size"] == 14.0 and t["background_color"] == clear
               and t["metadata"] == [] and t["timestamp"] == {"sec": 1, "nsec": 500_000_000} for t in first["texts"])
    assert first["circles"] == [] and first["metadata"] == [] and first["timestamp"] == {"sec": 1, "nsec": 500_000_000}
    assert all(p["fill_color"] == clear and p["outline_colors"] == [] and p["metadata"] == []
               and p["timestamp"] == {"sec": 1, "nsec": 500_000_000} for p in first["points"])
    # the second frame: feature 0 moved 80 px (0.1 in x), the others did not: one trail of two points
    _, second = ann[1]
    trails = [p for p in second["points"] if p["type"] == 3]
    assert len(trails) == 1 and trails[0]["outline_color"] == cyan
    assert trails[0]["points"] == [{"x": pytest.approx(400.0), "y": pytest.approx(321.0)},
                                   {"x": pytest.approx(480.0), "y": pytest.approx(321.0)}]


def test_the_target_scene(viewer_log: Path) -> None:
    ((t, scene),) = _by_topic(viewer_log)["/target/scene"]
    assert t == 1_500_000_000
    at0 = {"x": 0.0, "y": 0.0, "z": 0.0}
    up = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    red = {"r": 1.0, "g": 0.15, "b": 0.15, "a": 1.0}
    h = 0.05  # target.half_size: a 10 cm square, a 1 cm sphere at each corner
    assert scene == {"deletions": [], "entities": [{
        "timestamp": {"sec": 1, "nsec": 500_000_000}, "frame_id": "target", "id": "target",
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": True, "metadata": [], "arrows": [], "cylinders": [],
        "lines": [], "triangles": [], "texts": [], "models": [],
        "cubes": [{"pose": {"position": at0, "orientation": up}, "size": {"x": 2 * h, "y": 2 * h, "z": 0.002},
                   "color": {"r": 0.9, "g": 0.9, "b": 0.9, "a": 0.8}}],
        "spheres": [{"pose": {"position": {"x": x, "y": y, "z": 0.0}, "orientation": up},
                     "size": {"x": 0.01, "y": 0.01, "z": 0.01}, "color": red}
                    for x, y in ((-h, -h), (h, -h), (h, h), (-h, h))],
    }]}
    (e,) = scene["entities"]
    assert e["frame_id"] == "target" and e["timestamp"] == {"sec": 1, "nsec": 500_000_000}
    (cube,) = e["cubes"]
    assert cube["size"] == {"x": 0.1, "y": 0.1, "z": 0.002}
    assert [(s["pose"]["position"]["x"], s["pose"]["position"]["y"]) for s in e["spheres"]] == [
        (-0.05, -0.05), (0.05, -0.05), (0.05, 0.05), (-0.05, 0.05)]


def test_the_urdf_is_published_once(viewer_log: Path) -> None:
    ((t, m),) = _by_topic(viewer_log)["/robot_description"]
    assert t == 1_500_000_000 and m == {"data": URDF}


def test_events_as_log_lines_with_their_level(viewer_log: Path) -> None:
    lines = [(m["level"], m["message"]) for _, m in _by_topic(viewer_log)["/spjctl/log"]]
    assert lines == [
        (2, "mode_switch at k=2: sigma 2 -> 1"),
        (2, 'timing: {"p50_ms":1.5}'),
        (3, "safety_stop: deadline (late)"),  # a stop that is not the run's success is a warning
        (2, "safety_stop: converged (done)"),
        (4, "end: budget (3 iterations)"),  # a run that did not converge ends in an error line
        (2, "safety_stop: settled ()"),
        (2, "end: settled ()"),
        (2, "end: converged ()"),
        (2, "end: ? ()"),  # no reason recorded: not an error either
        (2, "mode_switch at k=None: sigma None -> None"),
    ]
    assert next(m for _, m in _by_topic(viewer_log)["/spjctl/log"]) == {
        "timestamp": {"sec": 2, "nsec": 0}, "level": 2, "message": "mode_switch at k=2: sigma 2 -> 1", "name": "spjctl",
        "file": "", "line": 0}
    _, first = _by_topic(viewer_log)["/spjctl/log"][0]
    assert first["timestamp"] == {"sec": 2, "nsec": 0} and first["name"] == "spjctl"


def test_controller_and_command_of_a_step_and_of_a_held_step(viewer_log: Path) -> None:
    data = read_log(viewer_log)
    c0, c1, _ = data.topic("/spjctl/controller")
    assert c0["delta_deg"] == pytest.approx(-45.0, abs=1e-12) and c0["sigma"] == 1 and c0["mode"] == "full"
    assert (c0["lam"], c0["err_norm"], c0["err_inf"], c0["cond"], c0["rank"]) == (0.5, 0.125, 0.0625, 2.0, 2)
    assert c0["held"] is False and c1["held"] is True and c1["sigma"] is None and c1["delta_deg"] is None
    cmds = data.topic("/spjctl/command")
    assert [c["qdot_cmd"] for c in cmds] == [[0.25, -0.5], [0.0, 0.0], [0.25, -0.5]]
    assert [c["qdot_applied"] for c in cmds] == [[0.25, -0.5], [0.0, 0.0], [0.25, -0.5]]
    o0 = data.topic("/spjctl/observation")[0]
    assert o0["cMo_true"] == np.eye(4).ravel().tolist() and o0["q"] == [math.pi / 2, math.pi]


def test_the_driver_facts_in_the_metadata(viewer_log: Path) -> None:
    with open(viewer_log, "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    di = meta["driver_info"]
    assert di["name"] == "two" and di["n_joints"] == "2" and di["roll_joint"] == "1"
    assert orjson.loads(di["eMc"]) == np.eye(4).ravel().tolist()
    assert orjson.loads(di["q_min"]) == [-1.0, None] and orjson.loads(di["q_max"]) == [1.0, None]  # inf: null
    assert orjson.loads(di["qdot_max"]) == [0.5, 0.5]
    assert orjson.loads(di["s_star"]) == [v for xy in S_STAR for v in xy]
    assert di["feature_noise"] == "0.002" and orjson.loads(di["injected"]) == {"depth_scale": 1.1}
    assert "kinematics" not in di  # no arm model given
    sp = meta["spjctl"]
    assert sp["schema_version"] == "2" and sp["seed"] == "0" and sp["driver"] == "viper850-sim"
    assert orjson.loads(sp["config"])["target"]["half_size"] == 0.05
    assert {"spjctl", "python", "numpy", "mcap"} <= set(orjson.loads(sp["versions"]))


def test_without_a_urdf_the_tf_is_the_camera_and_target_poses(tmp_path: Path) -> None:
    p = tmp_path / "plain.mcap"
    cfg = load_config(None, ["record.writer=inline"])
    with McapRecorder(p, cfg, _info(urdf=None, intrinsics=None)) as rec:
        rec.iteration(_step(0, 0.25, S_STAR))
        rec.iteration(_step(1, 0.5, S_STAR))
    msgs = _by_topic(p)
    assert "/robot_description" not in msgs and "/camera/calibration" not in msgs
    (_, tf0), (_, tf1) = msgs["/tf"]
    cam = tf0["transforms"][0]
    assert (cam["parent_frame_id"], cam["child_frame_id"]) == ("world", "camera")
    assert cam["timestamp"] == {"sec": 0, "nsec": 250_000_000}
    assert cam["translation"] == {"x": 1.0, "y": 2.0, "z": 3.0}
    assert cam["rotation"] == pytest.approx({"x": 0.0, "y": 0.0, "z": S45, "w": S45}, abs=1e-15)
    assert [x["child_frame_id"] for x in tf0["transforms"]] == ["camera", "target"]
    assert [x["child_frame_id"] for x in tf1["transforms"]] == ["camera"]  # the target does not move: once


# -- the URDF read by the writer ------------------------------------------------------------------
def _joint(kind: str = "revolute", origin: str = '<origin xyz="0 0 0" rpy="0 0 0"/>', axis: str = "",
           parent: str = '<parent link="a"/>', child: str = '<child link="b"/>', name: str = "j") -> str:
    return f'<robot name="r"><joint name="{name}" type="{kind}">{parent}{child}{origin}{axis}</joint></robot>'


def test_a_joint_turns_after_its_origin() -> None:
    from spjctl.record.urdf import LinkTransforms, parse_urdf

    # origin: a quarter turn about z; the joint: a quarter turn about its axis x, after it.
    # q = qz * qx = (0.5, 0.5, 0.5, 0.5) (the other order would give (0.5, -0.5, 0.5, 0.5))
    root, joints = parse_urdf(_joint(origin='<origin xyz="1 2 3" rpy="0 0 1.5707963267948966"/>',
                                     axis='<axis xyz="1 0 0"/>'))
    assert root == "a" and [(j.parent, j.child, j.index) for j in joints] == [("a", "b", 0)]
    (tf,) = LinkTransforms(joints)({"sec": 0, "nsec": 0}, np.array([math.pi / 2]))
    assert tf["translation"] == {"x": 1.0, "y": 2.0, "z": 3.0}
    for key in "xyzw":
        assert tf["rotation"][key] == pytest.approx(0.5, abs=1e-15), key
    # rpy is fixed-axis roll, pitch, yaw: R = Rz(y) Ry(p) Rx(r); roll and yaw a quarter turn each
    _, (j,) = parse_urdf(_joint(kind="fixed", origin='<origin rpy="1.5707963267948966 0 1.5707963267948966"/>'))
    assert j.quat == pytest.approx((0.5, 0.5, 0.5, 0.5), abs=1e-15) and j.index == -1
    _, (j,) = parse_urdf(_joint(kind="fixed", origin='<origin rpy="0 1.5707963267948966 0"/>'))
    assert j.quat == pytest.approx((0.0, S45, 0.0, S45), abs=1e-15)
    _, (j,) = parse_urdf(_joint(kind="fixed", origin=""))  # no origin: identity at the parent's origin
    assert j.xyz == (0.0, 0.0, 0.0) and j.quat == pytest.approx((0.0, 0.0, 0.0, 1.0), abs=1e-15)
    _, (j,) = parse_urdf(_joint(kind="continuous", origin=""))  # no axis: x
    assert j.axis == (1.0, 0.0, 0.0) and j.index == 0


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("<robot><joint", "not XML: "),
        (_joint(parent=""), "joint j: no parent or child link"),
        (_joint(parent="<parent/>"), "joint j: no parent or child link"),
        ('<robot><joint type="fixed"><child link="b"/></joint></robot>', "joint ?: no parent or child link"),
        ('<robot><joint name="t"><parent link="a"/><child link="b"/></joint></robot>',
         "joint t: type '' is not revolute, continuous or fixed"),
        (_joint(child='<child link=""/>'), "joint j: no parent or child link"),
        (_joint(origin='<origin xyz="0 0"/>'), "joint j origin xyz: not 3 finite numbers: '0 0'"),
        (_joint(origin='<origin rpy="0 nan 0"/>'), "joint j origin rpy: not 3 finite numbers: '0 nan 0'"),
        (_joint(origin='<origin xyz="0 zero 0"/>'), "joint j origin xyz: not 3 numbers: '0 zero 0'"),
        (_joint(axis='<axis xyz="0 0 0"/>'), "joint j: zero axis"),
        (_joint(kind="prismatic"), "joint j: type 'prismatic' is not revolute, continuous or fixed"),
        ('<robot><joint name="x" type="fixed"><parent link="a"/><child link="a"/></joint></robot>', "no root link"),
    ],
)
def test_a_urdf_that_is_not_a_kinematic_tree(text: str, message: str) -> None:
    from spjctl.record.urdf import UrdfError, parse_urdf

    with pytest.raises(UrdfError) as e:
        parse_urdf(text)
    assert str(e.value).startswith(message) and (message.endswith(": ") or str(e.value) == message)


def test_movable_joints_take_q_in_document_order() -> None:
    from spjctl.record.urdf import LinkTransforms, parse_urdf

    text = ('<robot name="r">'
            '<joint name="f" type="fixed"><parent link="a"/><child link="b"/></joint>'
            '<joint name="m1" type="revolute"><parent link="b"/><child link="c"/><axis xyz="0 0 1"/></joint>'
            '<joint name="m2" type="revolute"><parent link="c"/><child link="d"/><axis xyz="0 0 1"/></joint>'
            '<joint name="m3" type="continuous"><parent link="d"/><child link="e"/><axis xyz="0 0 1"/></joint>'
            "</robot>")
    root, joints = parse_urdf(text)
    assert root == "a" and [j.index for j in joints] == [-1, 0, 1, 2]
    tfs = LinkTransforms(joints)({"sec": 3, "nsec": 4}, np.array([math.pi, 0.0, math.pi]))
    assert [t["rotation"]["z"] for t in tfs] == pytest.approx([0.0, 1.0, 0.0, 1.0], abs=1e-15)
    assert [t["rotation"]["w"] for t in tfs] == pytest.approx([1.0, 0.0, 1.0, 0.0], abs=1e-15)
    assert all(t["timestamp"] == {"sec": 3, "nsec": 4} for t in tfs)


# -- the JSON encoding of version 2 ---------------------------------------------------------------------
def test_clean_leaves_out_what_json_cannot_carry_and_restore_puts_none_back() -> None:
    from spjctl.record.schemas import clean, restore

    a = np.array([1.0, 2.0])
    d = {"none": None, "nan": math.nan, "inf": -math.inf, "x": 1.5, "i": 3, "s": "txt", "b": False,
         "arr": a, "bad_arr": np.array([1.0, math.nan]), "ints": np.array([1, 2]), "f64": np.float64(0.25),
         "f64_nan": np.float64(math.nan), "f32": np.float32(0.5),
         "sub": {"y": None, "z": 2.0, "deeper": {"w": math.inf}}}
    out = clean(d)
    assert out["unset"] == ["none", "nan", "inf", "bad_arr", "f64_nan"]
    assert out["x"] == 1.5 and out["i"] == 3 and out["s"] == "txt" and out["b"] is False
    assert out["arr"] is a and out["ints"].tolist() == [1, 2]
    assert out["f64"] == 0.25 and out["f64"].__class__ is float and out["f32"] == 0.5 and out["f32"].__class__ is float
    assert out["sub"] == {"z": 2.0, "deeper": {"unset": ["w"]}, "unset": ["y"]}
    assert clean({"k": 1}) == {"k": 1}  # nothing left out: no "unset" key
    back = restore(orjson.loads(orjson.dumps(out, option=orjson.OPT_SERIALIZE_NUMPY)))
    assert back["none"] is None and back["nan"] is None and back["bad_arr"] is None and "unset" not in back
    assert back["sub"] == {"z": 2.0, "y": None, "deeper": {"w": None}}
    assert restore({"a": 1, "unset": []}) == {"a": 1}


def test_dataclass_fields_become_single_typed_schema_properties() -> None:
    import dataclasses

    from spjctl.record.schemas import _dataclass_properties

    @dataclasses.dataclass
    class D:
        n: int
        x: float
        name: str
        ok: bool
        maybe: float | None = None
        count: int | None = None

    assert _dataclass_properties(D) == {"n": {"type": "integer"}, "x": {"type": "number"}, "name": {"type": "string"},
                                        "ok": {"type": "boolean"}, "maybe": {"type": "number"},
                                        "count": {"type": "integer"}}


def test_versions_name_what_shaped_the_numbers() -> None:
    import platform
    from importlib.metadata import version

    from spjctl import __version__
    from spjctl.record.schemas import versions

    v = versions()
    assert v["spjctl"] == __version__ and v["python"] == platform.python_version() and v["numpy"] == np.__version__
    for pkg in ("mcap", "pydantic", "pybullet", "opencv-python-headless"):
        assert v[pkg] == version(pkg), pkg


# -- the file under the log -------------------------------------------------------------------------
def test_open_log_makes_folders_refuses_or_numbers_an_existing_log(tmp_path: Path) -> None:
    import os

    from spjctl.record.recorder import LogExistsError, open_log

    p = tmp_path / "a" / "b" / "run.mcap"
    fd, got = open_log(p)
    os.close(fd)
    assert got == p and p.exists()
    p.write_bytes(b"a previous run")
    with pytest.raises(LogExistsError, match="log exists"):
        open_log(p)  # overwriting must be asked for
    assert p.read_bytes() == b"a previous run"
    names = []
    for _ in range(2):
        fd, got = open_log(p, unique=True)
        os.close(fd)
        names.append(got.name)
    assert names == ["run-2.mcap", "run-3.mcap"] and p.read_bytes() == b"a previous run"
    fd, got = open_log(p, overwrite=True)
    os.close(fd)
    assert got == p and p.read_bytes() == b""  # replaced when asked
    fd, got = open_log(p, overwrite=True, unique=True)  # unique wins: nothing is replaced
    os.close(fd)
    assert got.name == "run-4.mcap"


def test_a_recorder_given_a_path_replaces_the_file_unless_told_not_to(tmp_path: Path) -> None:
    from spjctl.record.recorder import LogExistsError

    p = tmp_path / "r.mcap"
    p.write_bytes(b"old")
    cfg = load_config(None, ["record.writer=inline"])
    with McapRecorder(p, cfg, _info(urdf=None, intrinsics=None)) as rec:
        rec.iteration(_step(0, 0.0, S_STAR))
    assert len(read_log(p).topic("/spjctl/observation")) == 1
    with pytest.raises(LogExistsError):
        McapRecorder(p, cfg, _info(urdf=None, intrinsics=None), overwrite=False)


def test_whole_messages_of_a_step_and_a_held_step(tmp_path: Path) -> None:
    """Plain float64 records (they travel as rows of numbers to the writer): every message whole."""
    p = tmp_path / "rows.mcap"
    cfg = load_config(None, ["record.writer=inline"])
    law = cfg.controller.law
    step = IterationRecord(
        k=3, obs=Observation(t=0.125, q=np.array([0.5, -0.25]), s=np.array([[0.1, 0.2]]), Z=np.array([1.5]),
                             cMo=None, cMo_true=FMO, fMc_true=FMC, fMo_true=None),
        eJe=np.arange(12.0).reshape(6, 2),
        out=ControlOutput(qdot=np.array([0.25, -0.5]), sigma=2, lam=0.75, delta=math.pi / 2, err_norm=0.5,
                          err_inf=0.375, cond=4.0, rank=2, tie_break=True),
        applied=np.array([0.125, -0.25]))
    held = IterationRecord(
        k=4, obs=Observation(t=0.25, q=np.array([0.5, -0.25]), s=np.array([[0.3, 0.4]]), Z=np.array([2.0]),
                             cMo=np.eye(4), valid=False, reason="occluded"),
        eJe=None, out=None, applied=np.array([0.0, 0.0]))
    with McapRecorder(p, cfg, _info(urdf=None, intrinsics=None)) as rec:
        rec.iteration(step)
        rec.iteration(held)
    msgs = _by_topic(p)
    (t3, o3), (t4, o4) = msgs["/spjctl/observation"]
    assert (t3, t4) == (125_000_000, 250_000_000)
    assert o3 == {"k": 3, "t": 0.125, "q": [0.5, -0.25], "s": [0.1, 0.2], "Z": [1.5], "valid": True, "reason": "",
                  "eJe": list(np.arange(12.0)), "cMo_true": FMO.ravel().tolist(), "unset": ["cMo"]}
    assert o4 == {"k": 4, "t": 0.25, "q": [0.5, -0.25], "s": [0.3, 0.4], "Z": [2.0], "cMo": np.eye(4).ravel().tolist(),
                  "valid": False, "reason": "occluded", "unset": ["eJe", "cMo_true"]}
    (_, c3), (_, c4) = msgs["/spjctl/controller"]
    assert c3 == {"k": 3, "t": 0.125, "law": law, "sigma": 2, "mode": "rfm", "lam": 0.75, "delta_deg": 90.0,
                  "err_norm": 0.5, "err_inf": 0.375, "cond": 4.0, "rank": 2, "tie_break": True, "held": False}
    assert c4 == {"k": 4, "t": 0.25, "law": law, "held": True,
                  "unset": ["sigma", "mode", "lam", "delta_deg", "err_norm", "err_inf", "cond", "rank", "tie_break"]}
    (_, m3), (_, m4) = msgs["/spjctl/command"]
    assert m3 == {"k": 3, "t": 0.125, "qdot_cmd": [0.25, -0.5], "qdot_applied": [0.125, -0.25]}
    assert m4 == {"k": 4, "t": 0.25, "qdot_cmd": [0.0, 0.0], "qdot_applied": [0.0, 0.0]}
    ((_, tf3),) = msgs["/tf"]  # the held step has no camera pose: no transform
    (cam,) = tf3["transforms"]
    assert cam["child_frame_id"] == "camera" and cam["translation"] == {"x": 1.0, "y": 2.0, "z": 3.0}


def test_the_schema_builders() -> None:
    from spjctl.record.schemas import SCHEMAS, T_TF, _arr, _official, _t

    assert _t("time (s)") == {"type": "number", "description": "time (s)"}
    assert _arr("q (rad)") == {"type": "array", "items": {"type": "number"}, "description": "q (rad)"}
    assert _arr("keys", "string") == {"type": "array", "items": {"type": "string"}, "description": "keys"}
    path = Path(__file__).parent.parent / "spjctl" / "record" / "foxglove" / "FrameTransforms.json"
    assert _official("FrameTransforms") == json.loads(path.read_text()) == SCHEMAS[T_TF][1]


def test_a_step_at_a_non_finite_time_is_logged_at_zero(tmp_path: Path) -> None:
    p = tmp_path / "nan_t.mcap"
    with McapRecorder(p, load_config(None, ["record.writer=inline"]), _info(urdf=None, intrinsics=None)) as rec:
        rec.iteration(_step(0, math.nan, S_STAR))
    ((t, o),) = _by_topic(p)["/spjctl/observation"]
    assert t == 0 and "t" in o["unset"] and "t" not in o


def test_the_data_section_has_a_crc(tmp_path: Path) -> None:
    from mcap.records import DataEnd
    from mcap.stream_reader import StreamReader

    p = tmp_path / "crc.mcap"
    with McapRecorder(p, load_config(None, ["record.writer=inline"]), _info(urdf=None, intrinsics=None)) as rec:
        rec.iteration(_step(0, 0.0, S_STAR))
    raw = p.read_bytes()
    (end,) = [r for r in StreamReader(io.BytesIO(raw)).records if isinstance(r, DataEnd)]
    import zlib

    assert end.data_section_crc != 0 and end.data_section_crc == zlib.crc32(raw[: raw.rindex(b"\x0f\x04" + bytes(7))])


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation matrix (the test's own, independent of spjctl.geometry)."""
    x, y, z = axis / np.linalg.norm(axis)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * k @ k


def _quat_matrix(r: dict[str, float]) -> np.ndarray:
    x, y, z, w = r["x"], r["y"], r["z"], r["w"]
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_a_joint_of_any_origin_and_axis_turns_as_its_rotation_matrices() -> None:
    """origin . R(axis, q) with every component non-zero, against R = Rz(yaw) Ry(pitch) Rx(roll) and
    Rodrigues' formula built here."""
    from spjctl.record.urdf import LinkTransforms, parse_urdf

    r, p, y = 0.3, -0.7, 1.1
    axis = np.array([0.2, -0.5, 0.8])
    q = 0.9
    _, joints = parse_urdf(_joint(origin=f'<origin xyz="0 0 0" rpy="{r} {p} {y}"/>',
                                  axis=f'<axis xyz="{axis[0]} {axis[1]} {axis[2]}"/>'))
    (tf,) = LinkTransforms(joints)({"sec": 0, "nsec": 0}, np.array([q]))
    ex, ey, ez = np.eye(3)
    want = _rot(ez, y) @ _rot(ey, p) @ _rot(ex, r) @ _rot(axis, q)
    assert np.abs(_quat_matrix(tf["rotation"]) - want).max() < 1e-14
    assert sum(v * v for v in tf["rotation"].values()) == pytest.approx(1.0, abs=1e-15)
    _, (fixed,) = parse_urdf(_joint(kind="fixed", origin=f'<origin rpy="{r} {p} {y}"/>'))
    (tf,) = LinkTransforms([fixed])({"sec": 0, "nsec": 0}, np.zeros(0))
    assert np.abs(_quat_matrix(tf["rotation"]) - _rot(ez, y) @ _rot(ey, p) @ _rot(ex, r)).max() < 1e-14
