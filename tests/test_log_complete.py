"""The log is complete, and on disk when it must be (real MCAP files, read with mcap's own reader).

* every field the log's own schemas document is present, with its type, in every message;
* a ``safety_stop`` event is readable from the unfinished file as soon as it is recorded;
* ``spjctl recover`` keeps the config and driver metadata: the recovered log replays;
* every chunk's start/end times are its messages' first and last log times.
"""

from __future__ import annotations

import dataclasses
import io
import itertools
import json
from pathlib import Path
from typing import Any

import log_helpers
import pytest
from cli_helpers import spjctl
from mcap.reader import make_reader

from spjctl.config import load_config
from spjctl.driver import Observation, make_driver
from spjctl.loop import run_loop
from spjctl.record import McapRecorder, read_log

JSON_TYPES = {"integer": int, "number": (int, float), "string": str, "boolean": bool, "array": list,
              "object": dict, "null": type(None)}


def _type_ok(value: Any, schema: dict[str, Any]) -> bool:
    types = schema.get("type")
    if types is None:
        return True
    types = [types] if isinstance(types, str) else types
    return any(isinstance(value, JSON_TYPES[t]) and not (t in ("integer", "number") and isinstance(value, bool))
               for t in types)


def schemas_and_messages(path: Path) -> dict[str, tuple[dict[str, Any], list[dict[str, Any]]]]:
    """topic -> (its JSON schema as stored in the file, its decoded messages)."""
    out: dict[str, tuple[dict[str, Any], list[dict[str, Any]]]] = {}
    with open(path, "rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages(log_time_order=False):
            assert schema is not None and schema.encoding == "jsonschema"
            entry = out.setdefault(channel.topic, (json.loads(schema.data), []))
            entry[1].append(json.loads(msg.data))
    return out


def drop_frames(frames: set[int]) -> Any:
    class Dropping:
        def __init__(self, inner: Any) -> None:
            self._inner, self._k = inner, 0

        def __getattr__(self, name: str) -> Any:
            return getattr(self._inner, name)

        def read(self) -> Observation:
            o = self._inner.read()
            self._k += 1
            return dataclasses.replace(o, valid=False, reason="occluded") if self._k - 1 in frames else o

    return Dropping


@pytest.fixture(scope="module")
def held_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A recorded run with held steps (two dropouts), mode switches, images and the end events."""
    path = tmp_path_factory.mktemp("complete") / "held.mcap"
    cfg = load_config(None, ["scenario.roll_deg=90", "loop.threshold=1e-3", "record.image_every=10",
                             "camera.kind=rendered", "camera.hold_frames=3"])
    d = drop_frames({5, 6, 20})(make_driver(cfg))
    try:
        with McapRecorder(path, cfg, d.info) as rec:
            res = run_loop(cfg, d, rec)
    finally:
        d.close()
    assert res.converged, res.detail
    return path


def test_every_documented_field_is_in_every_message(held_log: Path) -> None:
    topics = schemas_and_messages(held_log)
    assert {"/spjctl/observation", "/spjctl/controller", "/spjctl/command", "/spjctl/events", "/tf",
            "/camera/image"} <= set(topics)
    held = [m for m in topics["/spjctl/controller"][1] if m.get("held")]
    assert len(held) == 3  # the dropped frames are in the log as held steps
    for topic, (schema, msgs) in topics.items():
        props = schema["properties"]
        for m in msgs:
            # present, or left out on purpose and named in the message's "unset" (log schema v2)
            unset = set(m.get("unset", []))
            missing = set(props) - set(m) - unset - {"unset"}
            assert not missing, f"{topic}: {sorted(missing)} missing in {m}"
            assert not unset & set(m), m
            for name, sub in props.items():
                if name in m:
                    assert _type_ok(m[name], sub), f"{topic}.{name} = {m[name]!r} is not {sub.get('type')}"


@pytest.mark.parametrize("writer", ["inline", "process"])
def test_safety_stop_is_on_disk_before_the_file_is_finished(tmp_path: Path, writer: str) -> None:
    path = tmp_path / "run.mcap"
    cfg = load_config(None, [f"record.writer={writer}", "record.flush_period_s=1000", "loop.max_iterations=20"])
    d = make_driver(cfg)
    try:
        with McapRecorder(path, cfg, d.info) as rec:
            assert rec.writer == writer
            run_loop(cfg, d, _StopAfterSafetyStop(rec, path))
    finally:
        d.close()


@pytest.mark.parametrize("writer", ["inline", "process"])
def test_safety_stop_is_on_disk_at_once_even_behind_a_busy_writer(tmp_path: Path, writer: str) -> None:
    cfg = load_config(None, [f"record.writer={writer}", "record.flush_period_s=1000"])
    d = make_driver(cfg)
    try:
        for i in range(5):
            path = tmp_path / f"busy{i}.mcap"
            with McapRecorder(path, cfg, d.info) as rec:
                for _ in range(3):  # large events first: the writer has work queued
                    rec.event(0.0, "note", {"text": "x" * 200_000})
                rec.event(0.1, "safety_stop", {"reason": "deadline"})
                now = read_log(path)
                assert not now.complete
                kinds = [e["kind"] for e in now.topic("/spjctl/events")]
                assert kinds == ["note", "note", "note", "safety_stop"]
    finally:
        d.close()


class _StopAfterSafetyStop:
    """A sink in front of the recorder: right after the safety_stop event it reads the file,
    which is still open (no footer), and checks the event and every iteration before it are there."""

    def __init__(self, rec: McapRecorder, path: Path) -> None:
        self.rec, self.path, self.iterations = rec, path, 0

    def iteration(self, r: Any) -> None:
        self.iterations += 1
        self.rec.iteration(r)

    def event(self, t: float, kind: str, data: dict[str, Any]) -> None:
        self.rec.event(t, kind, data)
        if kind == "safety_stop":
            now = read_log(self.path)
            assert not now.complete  # unfinished...
            ev = [e for e in now.topic("/spjctl/events") if e["kind"] == "safety_stop"]
            assert len(ev) == 1 and ev[0]["data"]["reason"] == "budget"  # ...but the stop is durable
            assert len(now.topic("/spjctl/observation")) == self.iterations == 20


def test_recovered_log_keeps_metadata_and_replays(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    r = spjctl("run", "--log", str(log), "--set", "record.flush_period_s=0.001", "--set", "scenario.roll_deg=120",
               "--set", "loop.threshold=1e-3")
    assert r.returncode == 0, r.stderr
    raw = log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(raw[: int(len(raw) * 0.6)])
    kept = [m for c in log_helpers.chunks(log) if c.end <= int(len(raw) * 0.6) for t, _, m in c.messages
            if t == "/spjctl/observation"]
    assert len(kept) > 10
    fixed = tmp_path / "fixed.mcap"
    r = spjctl("recover", str(cut), str(fixed))
    assert r.returncode == 0, r.stderr
    with open(log, "rb") as f:
        meta_before = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    with open(fixed, "rb") as f:
        meta_after = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    assert meta_after == meta_before and {"spjctl", "driver_info"} <= set(meta_after)
    assert log_helpers.messages(fixed, "/spjctl/observation") == kept
    r = spjctl("replay", str(fixed))  # the run's end is not in it: replay says so...
    assert r.returncode != 0 and "partial log" in r.stderr and "no end event" in r.stderr
    r = spjctl("replay", "--allow-partial", str(fixed))  # ...and replays what it holds when asked
    assert r.returncode == 0, r.stderr
    # every kept step whose command made it too was recomputed, exactly
    cmds = {c["k"] for c in log_helpers.messages(fixed, "/spjctl/command")}
    steps = sum(1 for o in kept if o["k"] in cmds and o["valid"])
    assert f"replayed {steps} steps; max |Δq̇| = 0 " in r.stdout


@pytest.mark.parametrize("writer", ["inline", "process"])
def test_chunk_times_are_their_messages_first_and_last(tmp_path: Path, writer: str) -> None:
    log = tmp_path / "run.mcap"
    r = spjctl("run", "--log", str(log), "--set", f"record.writer={writer}", "--set", "record.flush_period_s=0.001",
               "--set", "scenario.roll_deg=60", "--set", "loop.threshold=1e-3")
    assert r.returncode == 0, r.stderr
    fixed = tmp_path / "fixed.mcap"
    assert spjctl("recover", str(log), str(fixed)).returncode == 0
    for path in (log, fixed):
        chunks = [c for c in log_helpers.chunks(path) if c.messages]
        assert len(chunks) >= (3 if path is log else 1)
        for c in chunks:
            times = [t for _, t, _ in c.messages]
            assert (c.message_start_time, c.message_end_time) == (min(times), max(times)), path.name
        # and, over the file, in time order: each chunk starts no earlier than the previous ended
        for a, b in itertools.pairwise(chunks):
            assert b.message_start_time >= a.message_end_time


# -- partial() and recover() on hand-made files ------------------------------------------------------
def test_partial_says_why_in_one_line(tmp_path: Path) -> None:
    from spjctl.record import LogData

    p = tmp_path / "x.mcap"
    assert LogData(p, problems=["a"]).partial() == "a"
    assert LogData(p, problems=["a", "b"]).partial() == "a (and 1 more problem(s))"
    assert LogData(p, problems=["a", "b", "c"], complete=True).partial() == "a (and 2 more problem(s))"
    assert LogData(p).partial() == f"{p}: file was not finalized (no footer)"
    assert LogData(p, complete=True).partial() == f"{p}: no end event: the run's end was not recorded"

    def ended(n_obs: int, data: Any) -> LogData:
        return LogData(p, complete=True, messages={"/spjctl/observation": [{}] * n_obs,
                                                   "/spjctl/events": [{"kind": "end", "data": data}]})

    assert ended(3, {"metrics": {"iterations": 5}}).partial() == (
        f"{p}: ends before its recorded iteration count (3 observations, 5 iterations)")
    assert ended(5, {"metrics": {"iterations": 5}}).partial() is None
    assert ended(0, {"metrics": {}}).partial() is None and ended(0, None).partial() is None


def test_recover_any_mcap_into_a_new_directory(tmp_path: Path) -> None:
    from mcap.writer import Writer

    from spjctl.record import recover

    src = tmp_path / "any.mcap"
    with open(src, "wb") as f:
        w = Writer(f)
        w.start(profile="x", library="test")
        sid = w.register_schema("S", "jsonschema", b"{}")
        typed = w.register_channel("/typed", "json", sid)
        bare = w.register_channel("/bare", "json", 0)  # a channel without a schema
        for i in range(5):
            w.add_message(typed, i, b'{"i": %d}' % i, i)
            w.add_message(bare, i, b"{}", i)
        w.add_metadata("m", {"k": "v"})
        w.finish()
    dst = tmp_path / "new" / "dir" / "out.mcap"
    rep = recover(src, dst)
    assert rep.written == 10 and rep.dropped_orphans == 0 and rep.unverified == 0
    with open(dst, "rb") as f:
        r = make_reader(f)
        header, summary = r.get_header(), r.get_summary()
        assert header.profile == "" and header.library.endswith("(recovered)")
        assert summary is not None and summary.statistics.message_count == 10
        chans = {c.topic: c for c in summary.channels.values()}
        assert chans["/bare"].schema_id == 0
        assert summary.schemas[chans["/typed"].schema_id].name == "S"
        assert [dict(m.metadata) for m in r.iter_metadata()] == [{"k": "v"}]
    from mcap.records import DataEnd
    from mcap.stream_reader import StreamReader

    (end,) = [x for x in StreamReader(io.BytesIO(dst.read_bytes())).records if isinstance(x, DataEnd)]
    assert end.data_section_crc != 0  # data CRCs are written: a later flipped byte is detected
