"""The live view (issue 11.5): ``spjctl run --live`` and ``spjctl replay --live`` serve the
log's channels on foxglove-sdk's WebSocket server, seen here by a real client (the
``websockets`` package, subprotocol ``foxglove.sdk.v1``) on loopback; bad addresses and
damaged logs are one line and exit 2.
"""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from tests.cli_helpers import ROOT, one_line, spjctl

websockets = pytest.importorskip("websockets")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _watch(
    port: int, proc: subprocess.Popen[str], timeout: float = 90.0
) -> tuple[dict[int, str], dict[int, int]]:
    """Connect (retrying until the server is up), subscribe to every advertised channel,
    count the messages per channel until the server goes away."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=2)
            break
        except (TimeoutError, OSError):
            if proc.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"no server on {port}: {proc.stderr.read() if proc.stderr else ''}") from None
            await asyncio.sleep(0.05)
    topics: dict[int, str] = {}
    counts: dict[int, int] = {}
    assert ws.subprotocol == "foxglove.sdk.v1"
    try:
        while time.monotonic() < deadline:
            try:
                m = await asyncio.wait_for(ws.recv(), 5)
            except TimeoutError:
                if proc.poll() is not None:
                    break
                continue
            if isinstance(m, str):
                msg = json.loads(m)
                if msg["op"] == "advertise":
                    new = [c for c in msg["channels"] if c["id"] not in topics]
                    topics.update({c["id"]: c["topic"] for c in new})
                    subs = [{"id": c["id"], "channelId": c["id"]} for c in new]
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            else:
                op, sub_id, _ = struct.unpack_from("<BIQ", m)
                assert op == 1  # message data
                counts[sub_id] = counts.get(sub_id, 0) + 1
    except websockets.ConnectionClosed:
        pass
    return topics, counts


def _log_topics(path: Path) -> set[str]:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return {c.topic for c in summary.channels.values()}


def test_a_live_run_streams_every_channel_to_a_websocket_client(tmp_path: Path) -> None:
    port = _free_port()
    log = tmp_path / "live.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "spjctl", "run", "--live", f"127.0.0.1:{port}", "--log", str(log), "-q",
         "--set", "camera.kind=rendered", "--set", "camera.width=320", "--set", "camera.height=240",
         "--set", "record.image_every=4", "--set", "loop.max_iterations=60", "--set", "loop.deadline_factor=1000"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        topics, counts = asyncio.run(_watch(port, proc))
        _out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert f"live: ws://127.0.0.1:{port}" in err
    recorded = _log_topics(log)
    assert set(topics.values()) == recorded  # the same channels as the log
    assert {"/tf", "/robot_description", "/camera/image", "/camera/annotations", "/spjctl/log"} <= recorded
    silent = sorted(topics[c] for c in topics if counts.get(c, 0) == 0)
    assert not silent, f"no message on {silent}"
    # a simulator with --live ran in real time, and logged wall-clock times
    with open(log, "rb") as f:
        first = next(make_reader(f).iter_messages())[2].log_time
    assert abs(first / 1e9 - time.time()) < 600


def test_replay_live_plays_a_log_at_its_recorded_rate(tmp_path: Path) -> None:
    log = tmp_path / "r.mcap"
    assert spjctl("run", "--log", str(log), "-q", "--set", "loop.max_iterations=25").returncode in (0, 1)
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "spjctl", "replay", str(log), "--live", f"127.0.0.1:{port}", "--speed", "1"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    t0 = time.monotonic()
    try:
        topics, counts = asyncio.run(_watch(port, proc))
        out, _ = proc.communicate(timeout=60)
    finally:
        proc.kill()
    took = time.monotonic() - t0
    assert proc.returncode == 0 and "played" in out
    assert set(topics.values()) == _log_topics(log) and all(counts.get(c, 0) > 0 for c in topics)
    assert took >= 24 * 0.04  # 25 iterations of 40 ms, played at 1x


def test_bad_live_addresses_are_one_line_and_exit_2(tmp_path: Path) -> None:
    cases = {
        "127.0.0.1:abc": "is not a number",
        "127.0.0.1:80": "privileged",
        "127.0.0.1:70000": "outside 1-65535",
    }
    for addr, want in cases.items():
        r = spjctl("run", "--live", addr, "--log", str(tmp_path / "x.mcap"))
        assert r.returncode == 2 and want in one_line(r.stderr), (addr, r.stderr)
        assert "Traceback" not in r.stderr
    r = spjctl("run", "--live", "--no-record")
    assert r.returncode == 2 and "--no-record" in one_line(r.stderr)


def test_a_port_in_use_is_refused_before_the_run(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = spjctl("run", "--live", f"127.0.0.1:{port}", "--log", str(tmp_path / "busy.mcap"))
    assert r.returncode == 2 and "cannot listen there" in one_line(r.stderr)
    assert not (tmp_path / "busy.mcap").exists()  # refused before anything was created


def test_replay_live_refuses_a_damaged_log_and_a_bad_speed(tmp_path: Path) -> None:
    log = tmp_path / "ok.mcap"
    assert spjctl("run", "--log", str(log), "-q", "--set", "loop.max_iterations=20").returncode in (0, 1)
    damaged = tmp_path / "damaged.mcap"
    raw = log.read_bytes()
    damaged.write_bytes(raw[: len(raw) * 2 // 3])  # cut: no summary, no footer, half a chunk
    r = spjctl("replay", str(damaged), "--live", f"127.0.0.1:{_free_port()}")
    assert r.returncode == 2 and str(damaged) in one_line(r.stderr) and "spjctl recover" in r.stderr
    for speed in ("0", "-1", "nan"):
        r = spjctl("replay", str(log), "--live", f"127.0.0.1:{_free_port()}", "--speed", speed)
        assert r.returncode == 2 and "--speed" in one_line(r.stderr), r.stderr


def test_live_default_address_when_no_value_follows() -> None:
    from spjctl.cli import live_default_value

    assert live_default_value(["run", "--live"]) == ["run", "--live", "127.0.0.1:8765"]
    assert live_default_value(["run", "--live", "-q"]) == ["run", "--live", "127.0.0.1:8765", "-q"]
    assert live_default_value(["run", "--live", "cfg.yaml"]) == ["run", "--live", "127.0.0.1:8765", "cfg.yaml"]
    assert live_default_value(["run", "--live", "0.0.0.0:9000"]) == ["run", "--live", "0.0.0.0:9000"]
