"""Blocks of ring rows (the writer's block encoder, ``_LogWriter.rows``: 8 rows or more at a time)
decoded from real logs against values written by hand: every combination of the optional
arrays, a reason with a '%' in it, feature trails fed by the rows between two logged frames, rows
without ground truth and without a URDF (no /tf at all). The inline writer encodes its ring at
a drain: here at close, or before a frame (a row the ring does not carry), so each run below is
one or a few blocks of that size."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from test_log_encoders import PX, PY, S_STAR, U0, V0, _by_topic, _cfg, _info, _rec, _trails

from spjctl.record import McapRecorder

I16 = np.eye(4).ravel().tolist()


def test_a_block_with_every_combination_of_optional_arrays(tmp_path: Path) -> None:
    """cMo (pose estimate), eJe (absent on a held step) and cMo_true (absent on a real arm), each
    present or not, in one block of 16 rows: each message has exactly the present ones, the
    absent ones listed in unset, in the schema's order."""
    p = tmp_path / "opt.mcap"
    combos = [(c, e, t) for c in (True, False) for e in (True, False) for t in (True, False)] * 2
    with McapRecorder(p, _cfg("record.image_every=0"), _info(urdf=None)) as rec:
        for k, (cmo, eje, truth) in enumerate(combos):
            r = _rec(k, 0.01 * k, S_STAR, valid=cmo, truth=truth)
            r.obs.reason = "" if cmo else "pose_failed"
            r.obs.cMo = np.eye(4) if cmo else None
            if not eje:
                r.out, r.eJe, r.applied = None, None, np.zeros(2)
            rec.iteration(r)
    obs = [m for _, m in _by_topic(p)["/spjctl/observation"]]
    ctrl = [m for _, m in _by_topic(p)["/spjctl/controller"]]
    assert len(obs) == 16
    for k, ((cmo, eje, truth), o, c) in enumerate(zip(combos, obs, ctrl, strict=True)):
        want: dict[str, Any] = {"k": k, "t": 0.01 * k, "q": [0.0, 0.0], "s": [v for xy in S_STAR for v in xy],
                                "Z": [1.0] * 4}
        if cmo:
            want["cMo"] = I16
        want |= {"valid": cmo, "reason": "" if cmo else "pose_failed"}
        if eje:
            want["eJe"] = [1.0] * 12
        if truth:
            want["cMo_true"] = I16
        unset = [key for key, present in (("cMo", cmo), ("eJe", eje), ("cMo_true", truth)) if not present]
        if unset:
            want["unset"] = unset
        assert o == want, k
        assert list(o) == list(want), k  # the schema's order
        assert c["held"] is (not eje) and c["k"] == k


def test_a_reason_with_a_percent_sign_in_a_block(tmp_path: Path) -> None:
    p = tmp_path / "pct.mcap"
    reasons = ["50% occluded", "%s", "", "%%d"] * 3
    with McapRecorder(p, _cfg("record.image_every=0"), _info(urdf=None)) as rec:
        for k, why in enumerate(reasons):
            r = _rec(k, 0.01 * k, S_STAR, valid=not why)
            r.obs.reason = why
            rec.iteration(r)
    assert [m["reason"] for _, m in _by_topic(p)["/spjctl/observation"]] == reasons


def test_without_truth_or_urdf_a_block_has_no_transforms(tmp_path: Path) -> None:
    """A real arm without a URDF: nothing to draw, no /tf message at all (not an empty one)."""
    p = tmp_path / "notf.mcap"
    with McapRecorder(p, _cfg("record.image_every=0"), _info(urdf=None)) as rec:
        for k in range(12):
            rec.iteration(_rec(k, 0.01 * k, S_STAR, truth=False))
    msgs = _by_topic(p)
    assert "/tf" not in msgs and len(msgs["/spjctl/observation"]) == 12


def test_trails_follow_the_rows_between_two_logged_frames(tmp_path: Path) -> None:
    """image_every = 10: frames at k = 0, 10, 20, the 9 rows between them encoded as a block. Feature
    0 moves one pixel right each iteration, feature 2 one pixel down: the frame at k = 20 has a trail
    point for every iteration so far (the trail is fed by every row, framed or not)."""
    p = tmp_path / "trails.mcap"
    with McapRecorder(p, _cfg("record.image_every=10"), _info()) as rec:
        for k in range(21):
            s = np.array(S_STAR)
            s[0, 0] += k / PX
            s[2, 1] += k / PY
            rec.iteration(_rec(k, 0.01 * k, s, image=k % 10 == 0, corners=[[1.0, 2.0]]))
    ann = [m for _, m in _by_topic(p)["/camera/annotations"]]
    assert len(ann) == 3
    f0 = [{"x": PX * S_STAR[0][0] + U0 + k, "y": PY * S_STAR[0][1] + V0} for k in range(21)]
    f2 = [{"x": PX * S_STAR[2][0] + U0, "y": PY * S_STAR[2][1] + V0 + k} for k in range(21)]
    assert _trails(ann[0]) == []
    assert _trails(ann[1]) == [f0[:11], f2[:11]]
    assert _trails(ann[2]) == [f0, f2]
    assert json.dumps(ann[2]).count('"type": 3') == 2


def test_rows_at_times_beyond_int64_nanoseconds_in_a_block(tmp_path: Path) -> None:
    """A clock of 1e10 s (317 years: 1e19 ns, past what int64 holds, within MCAP's u64 log time):
    each row is logged at its time, exactly as a single row is."""
    p = tmp_path / "late.mcap"
    times = [1e10 + 0.0078125 * k for k in range(12)]  # (within half a flush period: one block)
    with McapRecorder(p, _cfg("record.image_every=0"), _info(urdf=None)) as rec:
        for k, t in enumerate(times):
            rec.iteration(_rec(k, t, S_STAR))
    obs = _by_topic(p)["/spjctl/observation"]
    assert [lt for lt, _ in obs] == [int(round(t * 1e9)) for t in times]
    assert [m["t"] for _, m in obs] == times
