"""docs/foxglove/spjctl.json references only what a run's log holds (issue 11.4).

Every topic a panel shows and every message path a plot draws is looked up in a default
run's log (the 180 deg SPJASM case, analytic camera): the topic has messages, the field
exists with a number in them (an array path's index is in range). The Image panel's topics
are looked up in a rendered-camera run: the analytic camera renders no frame.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import orjson
import pytest
from mcap.reader import make_reader

from spjctl.config import load_config
from spjctl.episode import run_episode

LAYOUT = Path(__file__).parents[1] / "docs" / "foxglove" / "spjctl.json"
PATH_RE = re.compile(r"^(?P<topic>/[A-Za-z0-9_/]+)\.(?P<field>[A-Za-z_][A-Za-z0-9_]*)(?:\[(?P<i>\d+)\])?$")


def _log(tmp: Path, name: str, *sets: str) -> dict[str, list[dict]]:
    cfg = load_config(None, [f"record.path={tmp / name}", *sets])
    _, path = run_episode(cfg)
    out: dict[str, list[dict]] = {}
    with open(path, "rb") as f:
        for _, ch, msg in make_reader(f).iter_messages():
            out.setdefault(ch.topic, []).append(orjson.loads(msg.data))
    return out


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, dict]:
    tmp = tmp_path_factory.mktemp("layout")
    return _log(tmp, "default.mcap"), _log(tmp, "rendered.mcap", "camera.kind=rendered", "loop.max_iterations=6")


@pytest.fixture(scope="module")
def seven_joints(tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[dict]]:
    """A Gen3 run (7 joints, as the Jaco-2): the joint series the Viper850 does not have."""
    return _log(tmp_path_factory.mktemp("layout7"), "gen3.mcap", "driver=gen3-sim", "loop.max_iterations=8")


def _panels(kind: str) -> dict[str, dict]:
    cfg = json.loads(LAYOUT.read_text())["configById"]
    return {k: v for k, v in cfg.items() if k.split("!")[0] == kind}


def test_the_layout_tree_places_every_configured_panel_once() -> None:
    layout = json.loads(LAYOUT.read_text())

    def leaves(node: object) -> list[str]:
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])  # type: ignore[index]

    placed = leaves(layout["layout"])
    assert sorted(placed) == sorted(layout["configById"]) and len(set(placed)) == len(placed)
    assert {p.split("!")[0] for p in placed} == {"Image", "3D", "Plot", "RosOut"}


def _numbers(log: dict[str, list[dict]], m: re.Match[str]) -> list[object]:
    msgs = log.get(m["topic"])
    assert msgs, f"{m[0]}: no message on {m['topic']}"
    values = [msg[m["field"]] for msg in msgs if m["field"] in msg]
    assert values, f"{m[0]}: no message has {m['field']}"
    if m["i"] is not None:
        values = [v[int(m["i"])] for v in values]
    assert all(isinstance(v, int | float) and not isinstance(v, bool) for v in values), m[0]
    return values


def test_every_plot_path_is_a_number_in_a_default_run(
    logs: tuple[dict, dict], seven_joints: dict[str, list[dict]]
) -> None:
    """Every path is a number in a default (Viper850, 6-joint) run, except the joint series past its
    6 joints; those are numbers in a 7-joint (Gen3) run, where every path is."""
    default, _ = logs
    paths = [p["value"] for panel in _panels("Plot").values() for p in panel["paths"]]
    assert len(paths) >= 1 + 14 + 1 + 2  # |e|, 7 + 7 q_dot, cond, delta and sigma
    for log in (default, seven_joints):
        n = len(log["/spjctl/command"][0]["qdot_cmd"])
        for path in paths:
            m = PATH_RE.match(path)
            assert m, path
            if m["i"] is not None and int(m["i"]) >= n:  # a joint this arm does not have: no series
                assert all(len(msg[m["field"]]) == n for msg in log[m["topic"]]), path
                continue
            _numbers(log, m)
    joints = [len(log["/spjctl/command"][0]["qdot_cmd"]) for log in (default, seven_joints)]
    assert joints == [6, 7]


def test_the_speed_plot_has_every_joint_of_the_largest_arm() -> None:
    """q̇ commanded and applied, one series per joint up to the 7 of the Jaco-2 and the Gen3."""
    from drivers.models import get_model
    from spjctl.config import ROBOT_MODELS

    most = max(get_model(name).n for name in ROBOT_MODELS)
    assert most == 7
    (panel,) = [p for k, p in _panels("Plot").items() if k == "Plot!spjctl-qdot"]
    series: dict[str, list[int]] = {}
    for p in panel["paths"]:
        m = PATH_RE.match(p["value"])
        assert m and m["topic"] == "/spjctl/command" and p["enabled"], p
        series.setdefault(m["field"], []).append(int(m["i"]))
    assert series == {"qdot_cmd": list(range(most)), "qdot_applied": list(range(most))}
    labels = [p["label"] for p in panel["paths"]]
    assert labels == [f"cmd {j}" for j in range(1, most + 1)] + [f"applied {j}" for j in range(1, most + 1)]


def test_every_topic_and_frame_the_panels_show_is_in_the_log(logs: tuple[dict, dict]) -> None:
    default, rendered = logs
    (three_d,) = _panels("3D").values()
    for topic in three_d["topics"]:
        assert default.get(topic), topic
    frames = {t["parent_frame_id"] for m in default["/tf"] for t in m["transforms"]}
    frames |= {t["child_frame_id"] for m in default["/tf"] for t in m["transforms"]}
    assert three_d["followTf"] in frames and {"camera", "target"} <= frames
    for layer in three_d["layers"].values():
        assert layer.get("frameId", "world") in frames
    (log_panel,) = _panels("RosOut").values()
    assert default.get(log_panel["topicToRender"])
    assert default[log_panel["topicToRender"]][0]["message"]  # a foxglove.Log line
    (image,) = _panels("Image").values()
    mode = image["imageMode"]
    for topic in (mode["imageTopic"], mode["calibrationTopic"], *mode["annotations"]):
        assert rendered.get(topic), topic
