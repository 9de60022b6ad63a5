"""MCAP recording, replay and damaged-file handling, on real MCAP files."""

from __future__ import annotations

from pathlib import Path

import log_helpers
import orjson
import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from spjctl import golden, laws
from spjctl.cli import app
from spjctl.config import load_config
from spjctl.episode import run_episode
from spjctl.record import SCHEMA_VERSION, SCHEMAS, T_CMD, T_CTRL, T_EVENT, T_OBS, T_TF, LogError, read_log, recover
from spjctl.replay import replay, resim

runner = CliRunner()


@pytest.fixture(scope="module")
def log180(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int]:
    p = tmp_path_factory.mktemp("rec") / "r180.mcap"
    # Flush often so the file has several chunks to damage and truncate.
    res, _ = run_episode(load_config(None, ["record.flush_period_s=0.002"]), p)
    assert res.converged
    return p, res.metrics.iterations


def test_every_topic_has_one_message_per_iteration(log180: tuple[Path, int]) -> None:
    path, iterations = log180
    with open(path, "rb") as f:  # the official reader, seeking via the summary
        summary = make_reader(f).get_summary()
    assert summary is not None
    counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    for topic in (T_OBS, T_CTRL, T_CMD, T_TF):
        assert counts[topic] == iterations
    schemas = {s.name for s in summary.schemas.values()}
    assert {"foxglove.FrameTransforms", "spjctl.Observation"} <= schemas
    assert all(s.encoding == "jsonschema" for s in summary.schemas.values())


def test_metadata_and_events(log180: tuple[Path, int]) -> None:
    data = read_log(log180[0])
    assert data.complete and not data.problems
    meta = data.metadata["spjctl"]
    assert int(meta["schema_version"]) == SCHEMA_VERSION
    assert meta["driver"] == "viper850-sim" and meta["seed"] == "0"
    assert {"spjctl", "numpy", "pybullet", "mcap", "python"} <= set(orjson.loads(meta["versions"]))
    assert data.config["controller"]["law"] == "spjasm"
    kinds = [e["kind"] for e in data.topic(T_EVENT)]
    assert kinds.count("mode_switch") == 2 and kinds[-1] == "end"  # none -> RFM -> full
    assert data.end_event()["data"]["reason"] == "converged"


def test_replay_180_is_exact(log180: tuple[Path, int]) -> None:
    r = replay(log180[0])
    assert r.steps == log180[1]
    assert r.max_diff == 0.0 and r.ok


def test_resim_reproduces_trajectory(log180: tuple[Path, int]) -> None:
    r = resim(log180[0])
    assert r.ok and r.max_q_diff == 0.0 and r.max_cmd_diff == 0.0


@pytest.mark.parametrize("g", golden.goldens(), ids=lambda g: g.name)
def test_golden_logs_replay(g: golden.Golden) -> None:
    assert g.log.exists(), f"missing golden log {g.log}: run `spjctl golden --rerecord`"
    r = golden.check(g)
    assert r.steps > 50
    assert r.ok, f"{g.name}: first mismatch at step {r.first_mismatch}, max diff {r.max_diff:.3g}"


def test_golden_set_covers_the_required_cases() -> None:
    names = {g.name for g in golden.goldens()}
    assert {"spjasm_180", "esm_140", "translation_x", "tilted_25_180"} <= names


def test_a_one_line_change_in_a_law_fails_the_regression(monkeypatch: pytest.MonkeyPatch) -> None:
    original = laws.adaptive_gain
    # One line: lambda_inf read as 1.001 x lambda_inf.
    monkeypatch.setattr(laws, "adaptive_gain", lambda x, a, b, c: original(x, a, 1.001 * b, c))
    g = next(g for g in golden.goldens() if g.name == "spjasm_180")
    r = golden.check(g)
    assert not r.ok and r.max_diff > 1e-6
    res = runner.invoke(app, ["golden"])
    assert res.exit_code == 1 and "mismatch" in res.output


# -- bad input ---------------------------------------------------------------


def _one_error_line(output: str) -> str:
    lines = [ln for ln in output.strip().splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, output
    return lines[0]


def test_non_mcap_file(tmp_path: Path) -> None:
    p = tmp_path / "notes.mcap"
    p.write_text("hello, I am not a log\n")
    with pytest.raises(LogError, match="not an MCAP file"):
        read_log(p)
    for cmd in (["info", str(p)], ["replay", str(p)]):
        r = runner.invoke(app, cmd)
        assert r.exit_code == 2
        assert "not an MCAP file" in _one_error_line(r.output)


def test_truncated_file_keeps_complete_chunks(log180: tuple[Path, int], tmp_path: Path) -> None:
    full = read_log(log180[0])
    raw = log180[0].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(raw[: len(raw) // 2])
    data = read_log(cut)
    assert not data.complete and data.problems
    # Exactly the observations of the chunks that end before the cut (read independently).
    kept = [m for c in log_helpers.chunks(log180[0]) if c.end <= len(raw) // 2 for t, _, m in c.messages if t == T_OBS]
    assert 0 < len(kept) < len(full.topic(T_OBS))
    assert data.topic(T_OBS) == kept
    assert data.topic(T_OBS) == full.topic(T_OBS)[: len(kept)]  # what is there is intact
    r = runner.invoke(app, ["info", str(cut)])
    assert r.exit_code == 2 and "ends inside a record" in r.output
    fixed = tmp_path / "fixed.mcap"
    recover(cut, fixed)
    again = read_log(fixed)
    assert again.complete and not again.problems
    assert again.topic(T_OBS) == data.topic(T_OBS)
    with open(fixed, "rb") as f:
        assert make_reader(f).get_summary() is not None


def test_flipped_byte_inside_a_chunk(log180: tuple[Path, int], tmp_path: Path) -> None:
    full = read_log(log180[0])
    assert full.chunks_ok >= 2
    raw = bytearray(log180[0].read_bytes())
    # Flip one byte in the middle of the second chunk that holds messages.
    with open(log180[0], "rb") as f:
        summary = make_reader(f).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    with_msgs = [c for c in chunks if c.message_index_offsets]
    target = with_msgs[1]
    raw[target.chunk_start_offset + target.chunk_length // 2] ^= 0xFF
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(raw))
    data = read_log(bad)
    assert data.chunks_bad == 1 and any("damaged chunk" in p for p in data.problems)
    # Every observation but those of the damaged chunk, the ones after it included.
    infos = log_helpers.chunks(log180[0])
    i = next(i for i, c in enumerate(infos) if c.start == target.chunk_start_offset)
    assert infos[i].count(T_OBS) > 0 and sum(c.count(T_OBS) for c in infos[i + 1 :]) > 0
    expect = [m for j, c in enumerate(infos) if j != i for t, _, m in c.messages if t == T_OBS]
    assert data.topic(T_OBS) == expect
    assert f"log time {infos[i].message_start_time}-{infos[i].message_end_time} ns" in " ".join(data.problems)
    r = runner.invoke(app, ["info", str(bad)])
    assert r.exit_code == 2 and "damaged chunk" in r.output


def test_newer_schema_version(log180: tuple[Path, int], tmp_path: Path) -> None:
    # Rewrite the log with schema_version bumped; the data stays readable.
    from mcap.writer import Writer

    src = read_log(log180[0])
    newer = tmp_path / "newer.mcap"
    with open(newer, "wb") as f:
        w = Writer(f)
        w.start()
        ch = {}
        for topic, (name, schema) in SCHEMAS.items():
            sid = w.register_schema(name, "jsonschema", orjson.dumps(schema))
            ch[topic] = w.register_channel(topic, "json", sid)
        meta = dict(src.metadata["spjctl"], schema_version=str(SCHEMA_VERSION + 1))
        w.add_metadata("spjctl", meta)
        for i, m in enumerate(src.topic(T_OBS)):
            w.add_message(ch[T_OBS], i, orjson.dumps(m), i)
        w.finish()
    data = read_log(newer)
    assert len(data.topic(T_OBS)) == len(src.topic(T_OBS))
    assert "schema version" in (data.check_version() or "")
    r = runner.invoke(app, ["replay", str(newer)])
    assert r.exit_code == 2 and "upgrade spjctl" in _one_error_line(r.output)
    r = runner.invoke(app, ["info", str(newer)])
    assert r.exit_code == 2 and "/spjctl/observation" in r.output


def test_replay_detects_tampered_command(log180: tuple[Path, int], tmp_path: Path) -> None:
    # The same log rewritten message by message (mcap's own writer): still exact...
    same = tmp_path / "same.mcap"
    log_helpers.rewrite(log180[0], same, lambda topic, m: m)
    r = runner.invoke(app, ["replay", str(same)])
    assert r.exit_code == 0 and "max |Δq̇| = 0 " in r.output
    # ...and with one recorded command off by 1e-9 rad/s on one joint at step 40, caught there.
    assert 40 < log180[1]

    def tamper(topic: str, m: dict) -> dict:
        if topic == T_CMD and m["k"] == 40:
            m["qdot_cmd"][5] += 1e-9
        return m

    bad = tmp_path / "tampered.mcap"
    log_helpers.rewrite(log180[0], bad, tamper)
    cmds = log_helpers.messages(bad, T_CMD)
    assert [c["qdot_cmd"] for c in cmds if c["k"] != 40] == [c["qdot_cmd"] for c in read_log(log180[0]).topic(T_CMD)
                                                              if c["k"] != 40]
    r = runner.invoke(app, ["replay", str(bad)])
    assert r.exit_code == 1
    assert "first at step 40" in r.output
    rep = replay(bad)
    assert rep.first_mismatch == 40 and rep.max_diff == pytest.approx(1e-9, rel=1e-3)
    # a tolerance above the change accepts it
    assert runner.invoke(app, ["replay", str(bad), "--tolerance", "1e-8"]).exit_code == 0


V1_LOG = Path(__file__).parent / "data" / "v1_spjasm_180.mcap"


def test_a_version_1_log_still_reads_and_replays() -> None:
    """The fixture was written by spjctl's first log format (unions, null for None)."""
    data = read_log(V1_LOG)
    assert data.schema_version == 1 and data.complete and not data.problems
    r = replay(V1_LOG, golden.GOLDEN_TOLERANCE)
    assert r.ok and r.steps == 176
    res = runner.invoke(app, ["info", str(V1_LOG)])
    assert res.exit_code == 0, res.output


def test_version_2_leaves_out_what_json_cannot_carry(tmp_path: Path) -> None:
    """None and NaN are absent from the file (listed in ``unset``) and None again once read;
    both writers alike (the writer process checks a whole batch at once)."""
    import numpy as np

    from spjctl.driver import DriverInfo, Observation
    from spjctl.record import McapRecorder
    from spjctl.sink import IterationRecord

    info = DriverInfo(name="hand", n_joints=2, q_min=np.array([-1.0, -2.0]), q_max=np.array([1.0, 2.0]),
                      qdot_max=np.array([0.5, 0.5]), eMc=np.eye(4), roll_joint=1)
    bad = Observation(t=0.0, q=np.array([0.5, 1.0]), s=np.array([[0.1, np.nan]]), Z=np.array([1.0]), cMo=None,
                      valid=False, reason="nan")
    good = Observation(t=0.04, q=np.array([0.5, 1.0]), s=np.array([[0.1, 0.2]]), Z=np.array([1.0]), cMo=None)
    for writer in ("inline", "process"):
        cfg = load_config(None, [f"record.writer={writer}"])
        p = tmp_path / f"{writer}.mcap"
        with McapRecorder(p, cfg, info) as rec:
            rec.iteration(IterationRecord(0, bad, None, None, np.zeros(2)))
            rec.iteration(IterationRecord(1, good, None, None, np.zeros(2)))
        with open(p, "rb") as f:
            raw = [orjson.loads(m.data) for _, ch, m in make_reader(f).iter_messages() if ch.topic == T_OBS]
        assert raw[0]["unset"] == ["s", "cMo", "eJe", "cMo_true"] and "s" not in raw[0], writer
        assert raw[1]["unset"] == ["cMo", "eJe", "cMo_true"] and raw[1]["s"] == [0.1, 0.2], writer
        obs = read_log(p).topic(T_OBS)
        assert obs[0]["s"] is None and obs[0]["cMo"] is None and obs[1]["eJe"] is None
        assert "unset" not in obs[0] and obs[0]["Z"] == [1.0]
    for topic in (T_OBS, T_CTRL, T_CMD, T_EVENT):  # no null anywhere in the schemas
        assert b'"null"' not in orjson.dumps(SCHEMAS[topic][1])


def test_nan_in_an_event_is_left_out_and_read_back_as_none(tmp_path: Path) -> None:
    from spjctl.driver import make_driver
    from spjctl.record import McapRecorder

    cfg = load_config(None, ["loop.max_iterations=3"])
    drv = make_driver(cfg)
    try:
        with McapRecorder(tmp_path / "e.mcap", cfg, drv.info) as rec:
            rec.event(0.5, "end", {"reason": "x", "detail": None, "metrics": {"max_cond": float("inf"), "n": 1}})
    finally:
        drv.close()
    with open(tmp_path / "e.mcap", "rb") as f:
        (msg,) = [orjson.loads(m.data) for _, ch, m in make_reader(f).iter_messages() if ch.topic == T_EVENT]
    assert msg == {"t": 0.5, "kind": "end", "data": {"reason": "x", "metrics": {"n": 1, "unset": ["max_cond"]},
                                                     "unset": ["detail"]}}
    (ev,) = read_log(tmp_path / "e.mcap").topic(T_EVENT)
    assert ev["data"] == {"reason": "x", "detail": None, "metrics": {"max_cond": None, "n": 1}}
