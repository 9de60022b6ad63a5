"""``spjctl bench --only live``: the loop's iteration with ``--live`` and a connected,
subscribed WebSocket client vs the same live run with no client (issue 11.5).

Paired: each run with a client sits between two without, so drifting machine load hits both
alike; the cost is the median of the differences. The runs are the 180 deg Viper850 case held
for a fixed number of iterations (a threshold no float reaches), recorded by the writer
process, which also serves the WebSocket (the loop's process only hands it its rows).
"""

from __future__ import annotations

import asyncio
import json
import socket
import statistics
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ITERATIONS = 1500


class _Client:
    """A websockets client on its own thread that (re)connects to the port, subscribes to
    every channel and reads everything; ``ready`` is set once subscribed to a server."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.ready = threading.Event()
        self.want = threading.Event()  # connect only while set (the runs without a client)
        self.messages = 0
        self._stop = False
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)
        self._thread.start()

    async def _run(self) -> None:
        import websockets

        while not self._stop:
            if not self.want.is_set():
                await asyncio.sleep(0.005)
                continue
            try:
                async with websockets.connect(
                    f"ws://127.0.0.1:{self.port}", subprotocols=["foxglove.sdk.v1"], open_timeout=1
                ) as ws:
                    async for m in ws:
                        if isinstance(m, str):
                            msg = json.loads(m)
                            if msg["op"] == "advertise":
                                subs = [{"id": c["id"], "channelId": c["id"]} for c in msg["channels"]]
                                await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                                self.ready.set()
                        else:
                            self.messages += 1
            except Exception:  # the server of the last run went away: wait for the next
                await asyncio.sleep(0.01)

    def stop(self) -> None:
        self._stop = True


def bench_live(repeat: int) -> dict[str, Any]:
    from spjctl.bench import _episode_cfg
    from spjctl.driver import make_driver
    from spjctl.loop import run_loop
    from spjctl.record import McapRecorder

    cfg = _episode_cfg([f"loop.max_iterations={ITERATIONS}", "loop.threshold=1e-300"])
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    client: _Client | None = None
    with tempfile.TemporaryDirectory() as tmp:
        n_run = [0]

        def one(with_client: bool) -> float:
            n_run[0] += 1
            drv = make_driver(cfg)
            if client is not None:
                client.ready.clear()
                (client.want.set if with_client else client.want.clear)()
            rec = McapRecorder(Path(tmp) / f"live{n_run[0]}.mcap", cfg, drv.info, live=("127.0.0.1", port))
            try:
                if with_client:
                    assert client is not None
                    if not client.ready.wait(10):
                        raise RuntimeError("the bench's WebSocket client did not connect")
                t0 = time.perf_counter()
                res = run_loop(cfg, drv, rec)
                dt = time.perf_counter() - t0
            finally:
                rec.close()
                drv.close()
            return dt / res.metrics.iterations

        one(False)
        client = _Client(port)
        alone, watched, diffs = [], [], []
        try:
            for _ in range(max(repeat, 5)):
                a, b, c = one(False), one(True), one(False)
                alone.append((a + c) / 2)
                watched.append(b)
                diffs.append(b - (a + c) / 2)
        finally:
            client.stop()
        received = client.messages
    med = statistics.median(alone)
    return {
        "iterations_per_run": ITERATIONS,
        "iteration_no_client_us": med * 1e6,
        "iteration_client_us": statistics.median(watched) * 1e6,
        "client_cost_us": statistics.median(diffs) * 1e6,
        "client_cost_fraction": statistics.median(diffs) / med,
        "client_messages": received,
        "pairs": len(diffs),
    }
