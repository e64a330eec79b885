"""Uplink benchmark: command -> ack latency and telemetry throughput over loopback.

Our client (hostlink.RobotClient) and a plain ``websockets`` client run against the same real
UplinkServer in the same run and are printed side by side (DESIGN §12).

    .venv/bin/python -P bench/uplink.py [--pings 500] [--seconds 2]

(``-P``: bench/protocol.py would otherwise shadow the protocol package.)
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import tempfile
from pathlib import Path

from websockets.asyncio.client import connect

from hostlink.client import RobotClient
from onboard.uplink import ClientInfo, UplinkParams, UplinkServer
from protocol.uplink import PROTOCOL_VERSION, Command, Event, EventKind, Role

TOKEN = "bench-token"


class NullRobot:
    def handle_command(self, command: Command, *, client: ClientInfo) -> None:
        return None

    def on_operator_change(self, present: bool) -> None:
        return None


def _pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


async def _plain_latency(url: str, n: int) -> list[float]:
    loop = asyncio.get_running_loop()
    async with connect(url, ping_interval=None, compression=None, proxy=None, max_size=2**24) as ws:
        hello = {"type": "hello", "protocol": PROTOCOL_VERSION, "token": TOKEN, "role": "observer"}
        await ws.send(json.dumps(hello))
        await ws.recv()
        out = []
        for i in range(n):
            t0 = loop.time()
            await ws.send(json.dumps({"type": "ping", "id": i}))
            while True:
                raw = await ws.recv()
                if isinstance(raw, str) and json.loads(raw).get("id") == i:
                    break
            out.append(loop.time() - t0)
        return out


async def _ours_latency(url: str, n: int) -> list[float]:
    async with RobotClient(url, TOKEN, Role.OBSERVER) as client:
        return [await client.ping() for _ in range(n)]


async def _throughput(server: UplinkServer, url: str, seconds: float) -> tuple[float, float]:
    """Events (not rate capped) received per second by each client, published flat out."""
    loop = asyncio.get_running_loop()
    counts = {"plain": 0, "ours": 0}
    stop = asyncio.Event()

    async def plain() -> None:
        async with connect(url, ping_interval=None, compression=None, proxy=None) as ws:
            hello = {"type": "hello", "protocol": PROTOCOL_VERSION, "token": TOKEN}
            await ws.send(json.dumps(hello))
            await ws.recv()
            while not stop.is_set():
                raw = await ws.recv()
                if isinstance(raw, str) and '"event"' in raw:
                    json.loads(raw)
                    counts["plain"] += 1

    async def ours() -> None:
        async with RobotClient(url, TOKEN) as client:
            async for _ in client.telemetry(kinds=["event"]):
                counts["ours"] += 1
                if stop.is_set():
                    return

    tasks = [asyncio.create_task(plain()), asyncio.create_task(ours())]
    await asyncio.sleep(0.3)
    counts.update(plain=0, ours=0)
    t0 = loop.time()
    while loop.time() - t0 < seconds:
        now = loop.time()
        server.publish(Event(stamp_s=now, kind=EventKind.INFO, message="bench"))
        await asyncio.sleep(0)
    elapsed = loop.time() - t0
    stop.set()
    for t in tasks:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
    return counts["plain"] / elapsed, counts["ours"] / elapsed


async def main(pings: int, seconds: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        token_file = Path(tmp) / "token"
        token_file.write_text(TOKEN)
        token_file.chmod(0o600)
        params = UplinkParams(host="127.0.0.1", port=0, token_file=token_file,
                              pose_rate_hz=1000.0, queue_depth=1024,
                              command_rate_limit_hz=1e6, command_burst=10**6)  # fmt: skip
        server = UplinkServer(params, NullRobot())
        bound: asyncio.Future[int] = asyncio.get_running_loop().create_future()
        serving = asyncio.create_task(server.serve(bound.set_result))
        url = f"ws://127.0.0.1:{await bound}/"
        plain = await _plain_latency(url, pings)
        ours = await _ours_latency(url, pings)
        print(f"command -> ack latency over loopback, {pings} pings (ms)")
        print(f"  {'client':<22}{'p50':>8}{'p99':>8}{'mean':>8}")
        for name, values in (("plain websockets", plain), ("hostlink.RobotClient", ours)):
            ms = [1000 * v for v in values]
            print(
                f"  {name:<22}{_pct(ms, 0.5):8.3f}{_pct(ms, 0.99):8.3f}{statistics.fmean(ms):8.3f}"
            )
        plain_rate, ours_rate = await _throughput(server, url, seconds)
        print(f"telemetry throughput, events published flat out for {seconds:g} s (msg/s received)")
        print(f"  {'plain websockets':<22}{plain_rate:10.0f}")
        print(f"  {'hostlink.RobotClient':<22}{ours_rate:10.0f}")
        print(f"  server counters: {server.counters()}")
        serving.cancel()
        await asyncio.gather(serving, return_exceptions=True)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pings", type=int, default=500)
    ap.add_argument("--seconds", type=float, default=2.0)
    a = ap.parse_args()
    asyncio.run(main(a.pings, a.seconds))
