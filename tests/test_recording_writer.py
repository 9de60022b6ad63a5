"""The writer process (record.writer = "process") against the inline writer: same bytes,
same messages, one reused child, fallback in daemonic processes, Ctrl-C ignored by the child."""

from __future__ import annotations

import multiprocessing
import os
import signal
from pathlib import Path

import numpy as np
import orjson
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from spjctl.config import load_config
from spjctl.controller import ControlOutput
from spjctl.driver import DriverInfo, Observation
from spjctl.episode import run_episode
from spjctl.record import SCHEMAS, T_CMD, T_CTRL, T_EVENT, T_OBS, T_TF, McapRecorder, read_log
from spjctl.record import process as recording_process
from spjctl.sink import IterationRecord

I4 = np.eye(4)


def _info() -> DriverInfo:
    return DriverInfo(
        name="hand",
        n_joints=2,
        q_min=np.array([-1.0, -2.0]),
        q_max=np.array([1.0, 2.0]),
        qdot_max=np.array([0.5, 0.5]),
        eMc=I4,
        roll_joint=1,
    )


def _chunks(p: Path) -> list[tuple[int, int, int, bytes]]:
    """Every chunk of a file, compressed bytes included (the metadata differs: it holds
    the config, and with it record.writer)."""
    with open(p, "rb") as f:
        return [
            (r.message_start_time, r.message_end_time, r.uncompressed_crc, r.data)
            for r in StreamReader(f, emit_chunks=True).records
            if isinstance(r, Chunk)
        ]


def _run_both(tmp_path: Path, sets: list[str]) -> tuple[Path, Path]:
    paths = []
    for writer in ("inline", "process"):
        p = tmp_path / f"{writer}.mcap"
        res, _ = run_episode(load_config(None, [*sets, f"record.writer={writer}"]), p)
        assert res.converged
        paths.append(p)
    return paths[0], paths[1]


def test_same_bytes_as_the_inline_writer(tmp_path: Path) -> None:
    # One flush at close only (no wall-clock flush): both files have the same chunks.
    a, b = _run_both(tmp_path, ["record.flush_period_s=1000"])
    assert _chunks(a) == _chunks(b) and len(_chunks(a)) >= 1
    data = read_log(b)
    assert data.complete and not data.problems
    n = len(data.topic(T_OBS))
    assert n == 177 and len(data.topic(T_CTRL)) == n == len(data.topic(T_CMD)) == len(data.topic(T_TF))


def test_same_messages_with_frequent_flushes(tmp_path: Path) -> None:
    # Flush times follow the wall clock, so the chunks differ; every message may not.
    a, b = _run_both(tmp_path, ["record.flush_period_s=0.002"])
    da, db = read_log(a), read_log(b)
    assert da.complete and db.complete and not db.problems
    assert db.chunks_ok > 3
    for topic in SCHEMAS:
        assert da.topic(topic) == db.topic(topic), topic
        assert da.log_times.get(topic) == db.log_times.get(topic), topic
    # The official seeking reader agrees (summary, indexes).
    with open(b, "rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages(topics=[T_OBS])) == 177


def _hand_records() -> list[IterationRecord]:
    """A held step (no control output, invalid features), int arrays, then a normal step."""
    fMo = np.array([[1.0, 0, 0, 0.5], [0, 1, 0, 0], [0, 0, 1, 2.0], [0, 0, 0, 1]])
    held = IterationRecord(
        k=0,
        obs=Observation(t=0.0, q=np.array([1, 2]), s=np.zeros((0, 2)), Z=np.zeros(0), cMo=None, valid=False,
                        reason="tag_not_found", fMc_true=I4, fMo_true=fMo),
        eJe=None,
        out=None,
        applied=np.array([0.0, 0.0]),
    )
    out = ControlOutput(qdot=np.array([0.25, -0.5]), sigma=2, lam=0.5, delta=np.pi / 2, err_norm=1.0,
                        err_inf=0.75, cond=3.0, rank=2, tie_break=True)
    step = IterationRecord(
        k=1,
        obs=Observation(t=0.04, q=np.array([0.125, 2.0]), s=np.array([[0.1, 0.2]]), Z=np.array([1.5]), cMo=I4,
                        fMc_true=I4[:, ::-1], fMo_true=fMo),  # a non-contiguous pose
        eJe=np.ones((6, 2)),
        out=out,
        applied=np.array([0.25, -0.5]),
    )
    return [held, step]


@pytest.mark.parametrize("writer", ["inline", "process"])
def test_hand_made_records(tmp_path: Path, writer: str) -> None:
    cfg = load_config(None, [f"record.writer={writer}"])
    p = tmp_path / "hand.mcap"
    with McapRecorder(p, cfg, _info()) as rec:
        assert rec.writer == writer
        for r in _hand_records():
            rec.iteration(r)
        rec.event(float("nan"), "end", {"reason": "hand", "n": np.array([1, 2])})
    data = read_log(p)
    assert data.complete and not data.problems
    o0, o1 = data.topic(T_OBS)
    assert o0["q"] == [1, 2] and isinstance(o0["q"][0], int)  # an int array stays ints
    assert o0["cMo"] is None and o0["eJe"] is None and o0["valid"] is False and o0["reason"] == "tag_not_found"
    assert o1["s"] == [0.1, 0.2] and o1["eJe"] == [1.0] * 12
    c0, c1 = data.topic(T_CTRL)
    # a held step accounts for every field of the schema: the law's are in "unset" (None when read)
    law_fields = ("sigma", "mode", "lam", "delta_deg", "err_norm", "err_inf", "cond", "rank", "tie_break")
    assert c0 == {"k": 0, "t": 0.0, "law": cfg.controller.law, **dict.fromkeys(law_fields), "held": True}
    assert c1["mode"] == "rfm" and c1["delta_deg"] == 90.0 and c1["tie_break"] is True and c1["rank"] == 2
    assert data.topic(T_CMD)[0]["qdot_cmd"] == [0.0, 0.0] and data.topic(T_CMD)[1]["qdot_cmd"] == [0.25, -0.5]
    tf0, tf1 = (m["transforms"] for m in data.topic(T_TF))
    # The static target goes out once; the camera pose is the reversed-columns identity.
    assert [t["child_frame_id"] for t in tf0] == ["camera", "target"] and len(tf1) == 1
    assert tf0[1]["translation"] == {"x": 0.5, "y": 0.0, "z": 2.0}
    assert tf1[0]["translation"] == {"x": 1.0, "y": 0.0, "z": 0.0}
    (end,) = data.topic(T_EVENT)
    assert end == {"t": 0.04, "kind": "end", "data": {"reason": "hand", "n": [1, 2]}}
    assert data.log_times[T_EVENT] == [40_000_000]


def test_hand_made_records_same_bytes(tmp_path: Path) -> None:
    out = []
    for writer in ("inline", "process"):
        p = tmp_path / f"{writer}.mcap"
        with McapRecorder(p, load_config(None, [f"record.writer={writer}"]), _info()) as rec:
            for r in _hand_records():
                rec.iteration(r)
            rec.event(0.04, "safety_stop", {"why": "hand"})
        out.append(_chunks(p))
    assert out[0] == out[1] and len(out[0]) == 1


def test_one_child_reused_and_interleaved_recorders(tmp_path: Path) -> None:
    cfg = load_config(None, ["record.writer=process"])
    a = McapRecorder(tmp_path / "a.mcap", cfg, _info())
    b = McapRecorder(tmp_path / "b.mcap", cfg, _info())
    assert a._proc is b._proc is not None
    ra, rb = _hand_records()
    a.iteration(ra)
    b.iteration(rb)
    b.close()
    a.iteration(rb)
    a.close()
    assert [o["k"] for o in read_log(tmp_path / "a.mcap").topic(T_OBS)] == [0, 1]
    assert [o["k"] for o in read_log(tmp_path / "b.mcap").topic(T_OBS)] == [1]
    pid = a._proc.pid
    c = McapRecorder(tmp_path / "c.mcap", cfg, _info())
    assert c._proc is not None and c._proc.pid == pid
    c.close()


def test_the_child_ignores_ctrl_c(tmp_path: Path) -> None:
    rec = McapRecorder(tmp_path / "c.mcap", load_config(None, ["record.writer=process"]), _info())
    assert rec._proc is not None
    for r in _hand_records():
        rec.iteration(r)
    os.kill(rec._proc.pid, signal.SIGINT)  # what Ctrl-C sends to the whole process group
    os.kill(rec._proc.pid, signal.SIGTERM)
    rec.close()
    assert read_log(tmp_path / "c.mcap").complete


def _writer_in_daemon(path: str, q: multiprocessing.Queue) -> None:  # type: ignore[type-arg]
    with McapRecorder(path, load_config(None, ["record.writer=process"]), _info()) as rec:
        rec.iteration(_hand_records()[1])
        q.put(rec.writer)


def test_daemonic_process_falls_back_to_inline(tmp_path: Path) -> None:
    ctx = multiprocessing.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_writer_in_daemon, args=(str(tmp_path / "d.mcap"), q), daemon=True)
    p.start()
    p.join(60)
    assert p.exitcode == 0 and q.get(timeout=5) == "inline"
    data = read_log(tmp_path / "d.mcap")
    assert data.complete and len(data.topic(T_OBS)) == 1


def test_config_default_and_bad_value(tmp_path: Path) -> None:
    from spjctl.config import ConfigError

    assert load_config(None, []).record.writer == "process"
    with pytest.raises(ConfigError, match=r"record\.writer"):
        load_config(None, ["record.writer=threads"])
    # The metadata's config records which writer wrote the log.
    p = tmp_path / "m.mcap"
    with McapRecorder(p, load_config(None, []), _info()):
        pass
    assert orjson.loads(read_log(p).metadata["spjctl"]["config"])["record"]["writer"] == "process"
    assert recording_process._PROC is not None and recording_process._PROC.owner == os.getpid()
