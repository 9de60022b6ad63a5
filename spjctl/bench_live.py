"""``spjctl bench --only live``: the loop's iteration with ``--live`` and a connected,
subscribed WebSocket client vs the same live run with no client (issue 11.5).

Paired: each run with a client sits between two without, so drifting machine load hits both
alike; the cost is the median of the differences. The runs are the 180 deg Viper850 case held
for a fixed number of iterations (a threshold no float reaches), recorded by the writer
process, which also serves the WebSocket (the loop's process only hands it its rows).
"""

from __future__ import annotations

import socket
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from spjctl.config import RunConfig

ITERATIONS = 1500


_CLIENT = r"""
import asyncio, json, sys, websockets

async def main(port):
    n = 0
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"]) as ws:
        try:
            async for m in ws:
                if isinstance(m, str):
                    msg = json.loads(m)
                    if msg["op"] == "advertise":
                        subs = [{"id": c["id"], "channelId": c["id"]} for c in msg["channels"]]
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                        print("ready", flush=True)
                else:
                    n += 1
        except websockets.ConnectionClosed:
            pass
    print(n, flush=True)

asyncio.run(main(int(sys.argv[1])))
"""


class _Client:
    """A websockets client in its own process (in this one it would take the GIL from the
    loop it measures): connects, subscribes to every channel, reads everything until the
    server goes away, then prints how many messages it got."""

    def __init__(self, port: int) -> None:
        import subprocess
        import sys

        self.proc = subprocess.Popen(
            [sys.executable, "-c", _CLIENT, str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        line = self.proc.stdout.readline() if self.proc.stdout else ""
        if line.strip() != "ready":
            self.proc.kill()
            raise RuntimeError(f"the bench's WebSocket client did not subscribe: {self.proc.stderr.read()[-300:]}")

    def messages(self) -> int:
        out, _ = self.proc.communicate(timeout=30)
        return int(out.split()[-1])


def bench_live(repeat: int, cfg: RunConfig) -> dict[str, Any]:
    """``cfg``: the 180 deg case of spjctl.bench, held for :data:`ITERATIONS` (the caller's)."""
    from spjctl.driver import make_driver
    from spjctl.loop import run_loop
    from spjctl.record import McapRecorder

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with tempfile.TemporaryDirectory() as tmp:
        n_run = [0]
        received = [0]

        def one(with_client: bool) -> float:
            n_run[0] += 1
            drv = make_driver(cfg)
            rec = McapRecorder(Path(tmp) / f"live{n_run[0]}.mcap", cfg, drv.info, live=("127.0.0.1", port))
            client = None
            try:
                if with_client:  # the server is up once the recorder is: connect, subscribe, then run
                    client = _Client(port)
                t0 = time.perf_counter()
                res = run_loop(cfg, drv, rec)
                dt = time.perf_counter() - t0
            finally:
                rec.close()
                drv.close()
                if client is not None:
                    received[0] += client.messages()
            return dt / res.metrics.iterations

        one(False)
        alone, watched, diffs = [], [], []
        for _ in range(max(repeat, 5)):
            a, b, c = one(False), one(True), one(False)
            alone.append((a + c) / 2)
            watched.append(b)
            diffs.append(b - (a + c) / 2)
    med = statistics.median(alone)
    return {
        "iterations_per_run": ITERATIONS,
        "iteration_no_client_us": med * 1e6,
        "iteration_client_us": statistics.median(watched) * 1e6,
        "client_cost_us": statistics.median(diffs) * 1e6,
        "client_cost_fraction": statistics.median(diffs) / med,
        "client_messages": received[0],
        "pairs": len(diffs),
    }
