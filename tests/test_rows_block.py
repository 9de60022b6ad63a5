"""The writer's block encoder (``_LogWriter.rows``: templates, one orjson call per array per
block) against its reference, ``_LogWriter.row`` on each row (the dicts and orjson per message):
the same messages, topic, log time and bytes, in the same order, on hand-made rows that reach
every branch: held steps, each optional array absent, tie-breaks, reasons and a law name with
characters JSON or %-formatting treat specially, signed zeros and extreme magnitudes, the
target moving inside a block, non-finite rows (the reference's own path) between
fast ones, a URDF with fixed and movable joints and none, the first row's statics, a live
server's path. And the /tf rotations against the URDF's forward kinematics by hand."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import orjson
import pytest
from mcap.reader import make_reader

from spjctl.controller import ControlOutput
from spjctl.driver import Observation
from spjctl.record import writer as writer_mod
from spjctl.record.ring import HEADER_BYTES, RowLayout, RowRing, finite_rows, row_record
from spjctl.record.urdf import STAMP, LinkTransforms, parse_urdf
from spjctl.sink import IterationRecord

N, P = 2, 2
URDF = """<robot name="r">
  <link name="base"/><link name="a"/><link name="b%s"/><link name="cam &quot;1&quot;"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="a"/>
    <origin xyz="0 0 0.25" rpy="0 0 0.5"/><axis xyz="0 0 1"/></joint>
  <joint name="fix" type="fixed"><parent link="a"/><child link="b%s"/>
    <origin xyz="0.1 -0.2 0" rpy="1.5707963267948966 0 0"/></joint>
  <joint name="j2" type="continuous"><parent link="b%s"/><child link="cam &quot;1&quot;"/>
    <origin xyz="0 0.3 0" rpy="0.1 0.2 0.3"/><axis xyz="1 1 0"/></joint>
</robot>"""
I4 = np.eye(4)


def _pose(shift: float) -> np.ndarray:
    m = np.eye(4)
    c, s = math.cos(shift), math.sin(shift)
    m[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    m[:3, 3] = [shift, -shift, 2.0]
    return m


def _recs() -> list[IterationRecord]:
    """Rows of every kind, in an order that puts each after a different predecessor."""
    out = []
    target = _pose(0.3)
    for k in range(24):
        held = k % 5 == 3
        o = None if held else ControlOutput(
            qdot=np.array([0.25, -0.5]) * (k - 3), sigma=(1, 2, 3)[k % 3], lam=0.5 + k,
            delta=(-0.0, math.pi / 3, 1e-300)[k % 3], err_norm=1.0 / (k + 1), err_inf=1e300 if k == 7 else 0.75,
            cond=3.0 + k, rank=2, tie_break=k % 4 == 1)
        valid = k % 6 not in (2, 5)
        reason = ("", 'lost "tag" %s', "ünïcode\n")[k % 3] if not valid else ""
        if k == 12:
            target = _pose(-1.25)  # the target moves: its new transform from this row on
        obs = Observation(
            t=0.04 * k, q=np.array([0.125 * k - 1.0, -0.0 if k % 2 else 2.0 ** -40]),
            s=np.array([[0.1, 0.2], [-0.3, 0.4]]) * (k + 1), Z=np.array([1.5, 2.5]) + k,
            cMo=_pose(0.01 * k) if valid else None, valid=valid, reason=reason,
            cMo_true=None if k % 7 == 4 else _pose(0.02 * k), fMc_true=_pose(0.5 + k), fMo_true=target)
        eJe = None if k % 8 == 6 else np.arange(12.0).reshape(6, 2) * (k - 10)
        out.append(IterationRecord(k=k, obs=obs, eJe=eJe, out=o, applied=np.array([0.25, -0.5]) * k))
    out[9].obs.s = np.array([[np.nan, 0.2], [0.3, 0.4]])  # non-finite: the reference's path
    out[15].out.cond = math.inf  # type: ignore[union-attr]
    out[18].obs.t = math.inf
    # A time whose ns are exactly half-way (t * 1e9 == j + 0.5, j even): round() goes to even.
    out[20].obs.t = next(t for j in range(2, 400, 2) if (t := (j + 0.5) / 1e9) * 1e9 == j + 0.5)
    return out


def _block(recs: list[IterationRecord]) -> tuple[RowLayout, np.ndarray, list[str]]:
    lay = RowLayout(N, P)
    ring = RowRing(lay, bytearray(HEADER_BYTES + 8 * lay.width * (len(recs) + 1)))
    reasons = [""]
    for r in recs:
        got = ring.put(r)
        if got is not True:
            assert isinstance(got, str)
            ring.reasons[got] = len(reasons)
            reasons.append(got)
            assert ring.put(r) is True
    return lay, ring.block(0, ring.count)[0], reasons


def _messages(p: Path) -> list[tuple[str, int, bytes]]:
    with open(p, "rb") as f:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


def _write(p: Path, viz: dict, lay: RowLayout, blk: np.ndarray, reasons: list[str], block: bool,
           split: int | None = None, off: int = 0) -> list[tuple[str, int, bytes]]:
    lw = writer_mod._LogWriter(p, 'law "%d"', {}, viz)
    lw._off = off
    if block:
        for part in ([blk] if split is None else [blk[:split], blk[split:]]):
            lw.rows(lay, part, reasons)
    else:
        for row, fin in zip(blk, finite_rows(lay, blk).tolist(), strict=True):
            head, arrays = row_record(lay, row, reasons)
            lw.row(head, arrays, fin)
    lw.finish()
    return _messages(p)


VIZ = {
    "urdf": {"urdf": URDF},
    "no urdf": {},
    "camera": {"intrinsics": [600.0, 610.0, 320.0, 240.0, 640, 480], "s_star": [0.1, 0.1, -0.1, 0.1],
               "half_size": 0.05, "trails": True, "urdf": URDF},
}


@pytest.mark.parametrize("split", [None, 1, 10])
@pytest.mark.parametrize("viz", list(VIZ))
def test_a_block_writes_the_bytes_row_writes(tmp_path: Path, viz: str, split: int | None,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    lay, blk, reasons = _block(_recs())
    ref = _write(tmp_path / "row.mcap", VIZ[viz], lay, blk, reasons, block=False)
    calls = []
    row = writer_mod._LogWriter.row
    monkeypatch.setattr(writer_mod._LogWriter, "row", lambda self, *a: calls.append(a[0][0]) or row(self, *a))
    got = _write(tmp_path / "rows.mcap", VIZ[viz], lay, blk, reasons, block=True, split=split)
    assert got == ref
    # row() wrote the first row, the three non-finite ones, a block smaller than SMALL_BLOCK
    assert calls == [0, 9, 15, 18]
    half = [ts for t, ts, _ in got if t == "/spjctl/observation"][20]
    assert half % 2 == 0 and half == round(_recs()[20].obs.t * 1e9)
    assert writer_mod._LogWriter.SMALL_BLOCK == 8
    topics = [t for t, _, _ in ref]
    assert topics.count("/spjctl/observation") == 24 and topics.count("/tf") >= 20
    if viz != "no urdf":
        assert "/robot_description" in topics


def test_a_wall_clock_offset_and_a_live_server(tmp_path: Path) -> None:
    """Log times shifted by the real-time offset (stamps too); with a live server every
    message goes through add() (the server's path) and the file is the same."""
    lay, blk, reasons = _block(_recs())
    off = 1_765_000_000_123_456_789
    ref = _write(tmp_path / "row.mcap", VIZ["urdf"], lay, blk, reasons, block=False, off=off)
    live = {**VIZ["urdf"], "live": ("127.0.0.1", 0)}
    got = _write(tmp_path / "rows.mcap", live, lay, blk, reasons, block=True, off=off)
    assert got == ref
    tf = orjson.loads(next(d for t, _, d in got if t == "/tf"))
    ns = next(ts for t, ts, _ in got if t == "/tf")
    assert ns >= off and tf["transforms"][0]["timestamp"] == {"sec": ns // 10**9, "nsec": ns % 10**9}


def _quat_mul(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def test_the_link_rotations_are_origin_times_the_axis_turn(tmp_path: Path) -> None:
    """By hand: j1 turns about z after rpy (0, 0, 0.5): a turn of 0.5 + q about z, quaternion
    (0, 0, sin((0.5+q)/2), cos((0.5+q)/2)); the fixed joint is its rpy alone; j2 turns about
    the unit (1, 1, 0)/sqrt 2 after its origin."""
    joints = parse_urdf(URDF)[1]
    lt = LinkTransforms(joints)
    q = np.array([[0.7, -1.1], [0.0, 0.0], [-3.0, 2.5]])
    rows = lt.json_rows(q)
    for qi, text in zip(q, rows, strict=True):
        tfs = orjson.loads(b"[" + text.replace(STAMP, b'{"sec":0,"nsec":0}') + b"]")
        assert [(t["parent_frame_id"], t["child_frame_id"]) for t in tfs] == [
            ("base", "a"), ("a", "b%s"), ("b%s", 'cam "1"')]
        r1 = tfs[0]["rotation"]
        h = (0.5 + qi[0]) / 2
        assert [r1["x"], r1["y"], r1["z"], r1["w"]] == pytest.approx([0.0, 0.0, math.sin(h), math.cos(h)], abs=1e-12)
        rf = tfs[1]["rotation"]
        assert [rf["x"], rf["y"], rf["z"], rf["w"]] == pytest.approx(
            [math.sin(math.pi / 4), 0.0, 0.0, math.cos(math.pi / 4)], abs=1e-12)
        s = math.sin(qi[1] / 2) / math.sqrt(2)
        want = _quat_mul(joints[2].quat, (s, s, 0.0, math.cos(qi[1] / 2)))
        r2 = tfs[2]["rotation"]
        assert [r2["x"], r2["y"], r2["z"], r2["w"]] == pytest.approx(want, abs=1e-12)
        assert tfs[0]["translation"] == {"x": 0.0, "y": 0.0, "z": 0.25}
        # and exactly what __call__ gives, number for number
        assert tfs == lt({"sec": 0, "nsec": 0}, qi)


def test_a_urdf_without_movable_joints() -> None:
    only_fixed = """<robot name="f"><link name="a"/><link name="b"/>
      <joint name="j" type="fixed"><parent link="a"/><child link="b"/><origin xyz="1 2 3"/></joint></robot>"""
    lt = LinkTransforms(parse_urdf(only_fixed)[1])
    rows = lt.json_rows(np.zeros((2, 0)))
    assert len(rows) == 2
    assert orjson.loads(b"[" + rows[0].replace(STAMP, b"1") + b"]") == lt(1, np.zeros(0))  # type: ignore[arg-type]
