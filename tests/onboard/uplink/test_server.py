"""The real UplinkServer over 127.0.0.1 with real websocket peers (raw and RobotClient)."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import numpy as np
import pytest
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed

from hostlink.client import CommandError, HandshakeRefused, RobotClient
from onboard.datatypes import OccupancyView
from protocol import uplink as u
from tests.hostlink.robotfake import TOKEN, FakeRobot, running_server, write_token


@pytest.fixture
def token_file(tmp_path: Path) -> Path:
    return write_token(tmp_path)


async def _raw(url: str, hello: dict[str, object] | str | None = None) -> ClientConnection:
    ws = await connect(url, ping_interval=None, compression=None, proxy=None)
    if hello is not None:
        await ws.send(hello if isinstance(hello, str) else json.dumps(hello))
    return ws


async def _recv_json(ws: ClientConnection, timeout_s: float = 5.0) -> dict[str, object]:
    while True:
        raw = await asyncio.wait_for(ws.recv(), timeout_s)
        if isinstance(raw, str):
            obj = json.loads(raw)
            assert isinstance(obj, dict)
            return obj


async def _reply_to(
    ws: ClientConnection, message_id: object, timeout_s: float = 5.0
) -> dict[str, object]:
    while True:
        obj = await _recv_json(ws, timeout_s)
        if obj.get("type") in ("ack", "error") and obj.get("id") == message_id:
            return obj


async def _close_code(ws: ClientConnection) -> int | None:
    with pytest.raises(ConnectionClosed):
        while True:
            await asyncio.wait_for(ws.recv(), 5.0)
    return ws.close_code


HELLO_OP = {"type": "hello", "protocol": 2, "token": TOKEN, "role": "operator"}
HELLO_OBS = {"type": "hello", "protocol": 2, "token": TOKEN, "role": "observer"}


async def test_handshake_welcome(token_file: Path) -> None:
    async with running_server(token_file, robot_name="ekans") as run:
        ws = await _raw(run.url, HELLO_OP)
        welcome = u.parse_server_message(json.dumps(await _recv_json(ws)))
        assert isinstance(welcome, u.Welcome)
        assert (welcome.robot_name, welcome.role, welcome.joint_count) == (
            "ekans",
            u.Role.OPERATOR,
            16,
        )
        assert welcome.rates.pose_hz == 20.0
        assert (welcome.command_burst, welcome.hello_timeout_s) == (40, 3.0)
        assert welcome.link_loss_timeout_s is None  # the fake robot carries on
        assert run.robot.operator_changes == [True]
        assert run.server.operator_last_seen_s is not None
        await ws.close()
        for _ in range(100):
            if run.robot.operator_changes == [True, False]:
                break
            await asyncio.sleep(0.01)
        assert run.robot.operator_changes == [True, False]


E = u.ErrorCode
C = u.CloseCode


@pytest.mark.parametrize(
    ("hello", "code", "close"),
    [
        ({**HELLO_OP, "token": "wrong"}, E.AUTH_FAILED, C.AUTH_FAILED),
        ({"type": "hello", "protocol": 2, "role": "operator"}, E.INVALID_FIELD, C.HANDSHAKE_FAILED),
        ({**HELLO_OP, "protocol": 1}, E.UNSUPPORTED_PROTOCOL, C.UNSUPPORTED_PROTOCOL),
        ({"type": "ping", "id": 1}, E.HANDSHAKE_REQUIRED, C.HANDSHAKE_FAILED),
        ("garbage", E.MALFORMED, C.HANDSHAKE_FAILED),
    ],
)
async def test_bad_handshakes_are_refused_with_documented_codes(
    token_file: Path, hello: dict[str, object] | str, code: u.ErrorCode, close: u.CloseCode
) -> None:
    async with running_server(token_file) as run:
        ws = await _raw(run.url, hello)
        reply = await _recv_json(ws)
        assert reply["type"] == "error"
        assert reply["code"] == code.value
        assert await _close_code(ws) == close
        assert run.server.counters().handshake_failures == 1
        assert run.robot.operator_changes == []


async def test_hello_timeout_closes_with_4001(token_file: Path) -> None:
    async with running_server(token_file, hello_timeout_s=0.2) as run:
        ws = await _raw(run.url)
        assert await _close_code(ws) == u.CloseCode.HELLO_TIMEOUT


async def test_second_operator_is_refused_until_the_first_releases(token_file: Path) -> None:
    async with running_server(token_file) as run:
        first = await _raw(run.url, HELLO_OP)
        await _recv_json(first)
        second = await _raw(run.url, HELLO_OP)
        reply = await _recv_json(second)
        assert reply["code"] == "operator_busy"
        assert await _close_code(second) == u.CloseCode.OPERATOR_BUSY
        await first.send(json.dumps({"type": "release", "id": "r"}))
        assert (await _reply_to(first, "r"))["result"] == {"role": "observer"}
        third = await _raw(run.url, HELLO_OP)
        assert (await _recv_json(third))["type"] == "welcome"
        assert run.robot.operator_changes == [True, False, True]
        # The released client is an observer now.
        await first.send(json.dumps({"type": "stop", "id": 5}))
        assert (await _reply_to(first, 5))["code"] == "not_operator"


async def test_every_command_round_trip_with_the_client(token_file: Path) -> None:
    async with (
        running_server(token_file) as run,
        RobotClient(run.url, TOKEN, u.Role.OPERATOR) as robot,
    ):
        assert await robot.set_goal(1.0, 2.0, yaw_deg=90) == {"goal": [1.0, 2.0]}
        assert await robot.cancel() is None
        assert await robot.stop() is None
        assert await robot.estop() is None
        assert await robot.release_estop() is None
        assert await robot.set_mode("follow") is None
        assert await robot.set_gait(30.0, 2.0, 0.785) is None
        assert await robot.set_steering(k_p=0.1) is None
        assert await robot.resume() is None
        saved = await robot.save_map("lab")
        assert saved == {"path": "/var/lib/snake-onboard/maps/lab.yaml"}
        assert await robot.ping() >= 0.0
        with pytest.raises(CommandError) as info:
            await robot.get_map()
        assert info.value.code is u.ErrorCode.UNAVAILABLE
        await robot.release()
        sent = [name for name, _ in run.robot.commands]
        assert sent == ["set_goal", "cancel", "stop", "estop", "release_estop", "set_mode",
                        "set_gait", "set_steering", "resume", "save_map"]  # fmt: skip
        assert all(info.role is u.Role.OPERATOR for _, info in run.robot.commands)


async def test_domain_errors_map_to_wire_codes(token_file: Path) -> None:
    async with (
        running_server(token_file) as run,
        RobotClient(run.url, TOKEN, u.Role.OPERATOR) as robot,
    ):
        with pytest.raises(CommandError) as info:
            await robot.set_goal(-1.0, 0.0)
        assert (info.value.code, info.value.message) == (
            u.ErrorCode.GOAL_REJECTED,
            "goal lies outside the map",
        )
        with pytest.raises(CommandError) as info:
            await robot.set_gait(amplitude_deg=50.0)
        assert info.value.code is u.ErrorCode.INVALID_PARAMETER
        with pytest.raises(CommandError) as info:
            await robot.release_estop()
        assert info.value.code is u.ErrorCode.INVALID_STATE
        assert robot.connected


async def test_observer_may_estop_but_not_command(token_file: Path) -> None:
    async with running_server(token_file) as run, RobotClient(run.url, TOKEN) as robot:
        assert robot.role is u.Role.OBSERVER
        with pytest.raises(CommandError) as info:
            await robot.set_goal(1.0, 1.0)
        assert info.value.code is u.ErrorCode.NOT_OPERATOR
        await robot.estop()
        assert run.robot.estopped
        assert [name for name, _ in run.robot.commands] == ["estop"]


async def test_bad_messages_get_errors_and_the_connection_stays(token_file: Path) -> None:
    async with running_server(token_file, max_message_bytes=1024) as run:
        ws = await _raw(run.url, HELLO_OP)
        await _recv_json(ws)
        cases = [
            ("not json", "malformed", None),
            (json.dumps({"type": "warp", "id": 1}), "unknown_type", 1),
            (json.dumps({"type": "set_gait", "id": 2, "amplitude_deg": 99}), "invalid_field", 2),
            (json.dumps({"type": "ping", "id": 3, "pad": "x" * 2000}), "too_large", 3),
            ('{"type": "set_goal", "id": 5, "x_m": NaN, "y_m": 0}', "malformed", 5),
            ('{"type": "set_goal", "id": 6, "x_m": 1, "y_m": -Infinity', "malformed", None),
            ("x" * 2000, "too_large", None),
            (json.dumps(HELLO_OP), "rejected", None),
        ]
        for raw, code, message_id in cases:
            await ws.send(raw)
            reply = await _recv_json(ws)
            assert (reply["type"], reply["code"], reply["id"]) == ("error", code, message_id)
        err = await ws.send(json.dumps({"type": "set_gait", "id": 9, "amplitude_deg": 99}))
        assert err is None
        reply = await _reply_to(ws, 9)
        assert reply["field"] == "amplitude_deg"
        await ws.send(json.dumps({"type": "ping", "id": 4}))
        assert (await _reply_to(ws, 4))["type"] == "ack"


async def test_frame_above_the_hard_limit_closes_with_1009(token_file: Path) -> None:
    async with running_server(token_file, max_message_bytes=1024, max_frame_bytes=4096) as run:
        ws = await _raw(run.url, HELLO_OP)
        await _recv_json(ws)
        await ws.send("x" * 10_000)
        assert await _close_code(ws) == u.CloseCode.MESSAGE_TOO_BIG


def _pose(t: float) -> u.Pose:
    return u.Pose(stamp_s=t, x_m=0.1 * t, y_m=0.0, yaw_rad=0.0)


async def test_telemetry_rates_and_latest_cache(token_file: Path) -> None:
    async with running_server(token_file) as run, RobotClient(run.url, TOKEN) as robot:
        loop = asyncio.get_running_loop()
        counts: dict[str, int] = {}

        async def consume() -> None:
            async for msg in robot.telemetry():
                counts[msg.type] = counts.get(msg.type, 0) + 1  # type: ignore[attr-defined]

        consumer = asyncio.create_task(consume())
        t0 = loop.time()
        window_s = 1.5
        k = 0
        while loop.time() - t0 < window_s:  # a 100 Hz publisher of every stream
            now = loop.time()
            run.server.publish(_pose(now))
            run.server.publish(u.Status(stamp_s=now, mode=u.RobotMode.IDLE))
            run.server.publish(u.Joints(stamp_s=now, targets_deg=[0.0] * 16, actual_deg=[0.0] * 16))
            run.server.publish(u.Scan(stamp_s=now, pose=u.ScanPose(x_m=0, y_m=0, yaw_rad=0),
                                      angles_rad=[0.0], ranges_m=[1.0]))  # fmt: skip
            k += 1
            await asyncio.sleep(max(0.0, t0 + k * 0.01 - loop.time()))
        run.server.publish(u.Event(stamp_s=loop.time(), kind=u.EventKind.GOAL_REACHED))
        await asyncio.sleep(0.2)
        consumer.cancel()
        # Generous bounds around rate x window: pose 20 Hz, joints 10, scan 5, status 2.
        assert 0.6 * 20 * window_s <= counts["pose"] <= 20 * window_s + 2
        assert 0.6 * 10 * window_s <= counts["joints"] <= 10 * window_s + 2
        assert 0.6 * 5 * window_s <= counts["scan"] <= 5 * window_s + 2
        assert 2 <= counts["status"] <= 2 * window_s + 2
        assert counts["event"] == 1
        assert isinstance(robot.latest[u.TelemetryKind.POSE], u.Pose)
        assert isinstance(robot.latest[u.TelemetryKind.EVENT], u.Event)


async def test_wants_tells_publishers_whether_a_message_would_go_out(token_file: Path) -> None:
    async with running_server(token_file) as run:
        assert not run.server.wants(u.TelemetryKind.POSE)  # nobody connected: build nothing
        async with RobotClient(run.url, TOKEN):
            await _wait_for(lambda: bool(run.server.clients))
            now = asyncio.get_running_loop().time()
            assert run.server.wants(u.TelemetryKind.POSE)
            run.server.publish(_pose(now))
            assert not run.server.wants(u.TelemetryKind.POSE)  # the 20 Hz gate just passed one
            assert run.server.wants(u.TelemetryKind.SCAN)  # its own gate is untouched
            assert run.server.wants(u.TelemetryKind.EVENT)  # events are not gated
            await asyncio.sleep(0.06)
            assert run.server.wants(u.TelemetryKind.POSE)


def _view(cells: np.ndarray, version: int = 0, origin_y_m: float = -2.0) -> OccupancyView:  # type: ignore[type-arg]
    return OccupancyView(cells=cells.astype(np.int8), resolution_m=0.05, origin_x_m=-1.0,
                         origin_y_m=origin_y_m, version=version)  # fmt: skip


async def _wait_for(predicate: object, timeout_s: float = 5.0) -> None:
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    while not predicate():  # type: ignore[operator]
        assert loop.time() - t0 < timeout_s, "condition not met in time"
        await asyncio.sleep(0.02)


async def test_map_full_on_connect_then_changed_tiles(token_file: Path) -> None:
    async with running_server(token_file, map_rate_hz=20.0, map_tile_cells=16) as run:
        cells = np.full((40, 50), -1, dtype=np.int8)
        cells[:20, :20] = 0
        run.server.publish_map(_view(cells))
        async with RobotClient(run.url, TOKEN) as robot:
            await _wait_for(lambda: robot.map.complete)
            snap = robot.map_snapshot()
            assert snap is not None
            np.testing.assert_array_equal(snap.cells, cells)
            assert (snap.origin_x_m, snap.origin_y_m, snap.resolution_m) == (-1.0, -2.0, 0.05)
            first = robot.latest[u.TelemetryKind.MAP]
            assert isinstance(first, u.MapMessage) and first.full
            assert len(first.tiles) == 4  # the all-unknown tiles were left out
            cells[35, 45] = 100
            run.server.publish_map(_view(cells))
            await _wait_for(lambda: robot.map.complete and robot.map_snapshot().version == 2)  # type: ignore[union-attr]
            diff = robot.latest[u.TelemetryKind.MAP]
            assert (
                isinstance(diff, u.MapMessage) and not diff.full and diff.tiles == [(2, 2)]
            )  # row 35 // 16 = 2, column 45 // 16 = 2 on the lattice from the first origin
            np.testing.assert_array_equal(robot.map_snapshot().cells, cells)  # type: ignore[union-attr]
            assert await robot.get_map() == {"version": 2}
            await _wait_for(lambda: robot.latest[u.TelemetryKind.MAP].full)  # type: ignore[attr-defined]
            # The map grows 20 rows down: the client grows its grid and gets the new tiles only.
            grown = np.full((60, 50), -1, dtype=np.int8)
            grown[20:] = cells
            grown[2, 3] = 0
            run.server.publish_map(_view(grown, origin_y_m=-3.0))
            await _wait_for(
                lambda: robot.map_snapshot().cells.shape == (60, 50) and robot.map.complete
            )  # type: ignore[union-attr]
            np.testing.assert_array_equal(robot.map_snapshot().cells, grown)  # type: ignore[union-attr]
            after = robot.latest[u.TelemetryKind.MAP]
            assert isinstance(after, u.MapMessage) and not after.full
            assert after.tiles == [(0, -2)]  # lattice row -18 // 16 = -2, column 3 // 16 = 0


async def test_path_is_sent_to_late_joiners(token_file: Path) -> None:
    async with running_server(token_file) as run:
        run.server.publish(
            u.PathMessage(stamp_s=1.0, waypoints=[(0, 0), (1, 0)], curve=[(0, 0), (1, 0)])
        )
        async with RobotClient(run.url, TOKEN) as robot:
            await _wait_for(lambda: u.TelemetryKind.PATH in robot.latest)


async def test_flood_is_answered_and_the_control_loop_keeps_its_ticks(token_file: Path) -> None:
    n_messages = 2_000
    async with running_server(
        token_file, command_rate_limit_hz=50.0, command_burst=50, receive_rate_hz=1000.0
    ) as run:
        loop = asyncio.get_running_loop()
        period_s = 0.02
        ticks = 0
        # replies the reader had received at each tick: a server that handled the flood
        # without yielding would let the loop tick only before or after it
        replies_at_tick: list[int] = []
        replies: dict[str, int] = {}
        stop = asyncio.Event()

        async def control_loop() -> None:  # a 50 Hz loop scheduled at t0 + k * period
            nonlocal ticks
            t0 = loop.time()
            k = 0
            while not stop.is_set():
                k += 1
                await asyncio.sleep(max(0.0, t0 + k * period_s - loop.time()))
                ticks += 1
                replies_at_tick.append(sum(replies.values()))
                run.server.publish(_pose(loop.time()))

        ws = await _raw(run.url, HELLO_OP)
        await _recv_json(ws)
        control = asyncio.create_task(control_loop())

        async def read() -> None:
            got = 0
            while got < n_messages:
                obj = await _recv_json(ws, timeout_s=30.0)
                if obj["type"] in ("ack", "error"):
                    got += 1
                    key = "ack" if obj["type"] == "ack" else str(obj["code"])
                    replies[key] = replies.get(key, 0) + 1

        reader = asyncio.create_task(read())
        for i in range(n_messages):
            await ws.send(json.dumps({"type": "ping", "id": i}))
            if i % 10 == 0:
                await asyncio.sleep(0)
        await asyncio.wait_for(reader, 60.0)
        # The connection is still usable and an e-stop is never rate limited.
        await ws.send(json.dumps({"type": "estop", "id": "e"}))
        assert (await _reply_to(ws, "e"))["type"] == "ack"
        stop.set()
        await control
        assert sum(replies.values()) == n_messages
        assert replies["ack"] >= 50
        assert replies["rate_limited"] >= n_messages // 2
        assert set(replies) == {"ack", "rate_limited"}
        # the loop kept ticking while the flood was being answered (how late each tick ran is
        # a timing figure: bench/uplink.py and bench/service.py measure it)
        during = [n for n in replies_at_tick if 0 < n < n_messages]
        assert len(during) >= 5, f"control loop starved: {ticks} ticks, {len(during)} mid-flood"


async def test_eight_observers_and_an_operator_at_full_rates(token_file: Path) -> None:
    async with running_server(token_file) as run:
        loop = asyncio.get_running_loop()
        clients = [RobotClient(run.url, TOKEN, u.Role.OPERATOR)] + [
            RobotClient(run.url, TOKEN) for _ in range(8)
        ]
        for c in clients:
            await c.connect()
        try:
            counts = [0] * len(clients)

            async def consume(i: int) -> None:
                async for _ in clients[i].telemetry(kinds=["pose"]):
                    counts[i] += 1

            consumers = [asyncio.create_task(consume(i)) for i in range(len(clients))]
            t0 = loop.time()
            k = 0
            window_s = 1.0
            while loop.time() - t0 < window_s:
                now = loop.time()
                run.server.publish(_pose(now))
                run.server.publish(
                    u.Joints(stamp_s=now, targets_deg=[0.0] * 16, actual_deg=[0.0] * 16)
                )
                run.server.publish(u.Status(stamp_s=now, mode=u.RobotMode.TRACKING))
                k += 1
                await asyncio.sleep(max(0.0, t0 + k * 0.02 - loop.time()))
            await asyncio.sleep(0.1)
            assert await clients[0].stop() is None
            for c in consumers:
                c.cancel()
            assert all(0.6 * 20 * window_s <= n <= 20 * window_s + 2 for n in counts), counts
            assert run.server.counters().clients == 9
        finally:
            for c in clients:
                await c.close()


async def test_slow_client_drops_oldest_telemetry(token_file: Path) -> None:
    async with running_server(token_file, queue_depth=8) as run:
        ws = await _raw(run.url, HELLO_OBS)
        await _recv_json(ws)
        # Publish far more than the queue holds without yielding: the sender cannot drain.
        for i in range(500):
            run.server.publish(u.Event(stamp_s=float(i), kind=u.EventKind.INFO, message=str(i)))
        received = [await _recv_json(ws) for _ in range(8)]
        assert [m["message"] for m in received] == [str(i) for i in range(492, 500)]
        assert run.server.counters().telemetry_dropped == 492


async def test_refuses_to_start_with_a_readable_token_file(tmp_path: Path) -> None:
    from onboard.errors import ConfigError

    loose = write_token(tmp_path, mode=0o644)
    with pytest.raises(ConfigError, match="chmod 600"):
        async with running_server(loose):
            pass


async def test_robot_port_failure_is_an_internal_error(token_file: Path) -> None:
    class Broken(FakeRobot):
        def handle_command(self, command, *, client):  # type: ignore[no-untyped-def]
            raise RuntimeError("boom")

    async with (
        running_server(token_file, robot=Broken()) as run,
        RobotClient(run.url, TOKEN, u.Role.OPERATOR) as robot,
    ):
        with pytest.raises(CommandError) as info:
            await robot.stop()
        assert info.value.code is u.ErrorCode.INTERNAL
        assert "boom" in info.value.message
        assert await robot.ping() >= 0.0


async def test_client_handshake_refusal_is_typed(token_file: Path) -> None:
    async with running_server(token_file) as run:
        with pytest.raises(HandshakeRefused) as info:
            async with RobotClient(run.url, "nope"):
                pass
        assert info.value.code is u.ErrorCode.AUTH_FAILED
