"""Flow control of the uplink: token bucket, rate gate, bounded queue (times given as args)."""

from __future__ import annotations

from onboard.uplink.flow import QueueItem, RateGate, TelemetryQueue, TokenBucket


def _admitted(gate: RateGate, times: list[float]) -> int:
    return sum(gate.admit(t) for t in times)


def test_rate_gate_thins_a_fast_publisher_to_its_rate() -> None:
    times = [k * 0.02 for k in range(500)]  # 50 Hz for 10 s
    assert 195 <= _admitted(RateGate(20.0), times) <= 201


def test_rate_gate_passes_a_jittery_publisher_at_its_own_rate() -> None:
    jitter = [0.0, 0.004, -0.003, 0.002, -0.004]
    times = [k * 0.05 + jitter[k % 5] for k in range(1, 201)]  # 20 Hz with +-4 ms jitter
    assert _admitted(RateGate(20.0), times) == 200


def test_rate_gate_does_not_burst_after_a_pause() -> None:
    gate = RateGate(10.0)
    assert gate.admit(0.0)
    assert gate.admit(100.0)
    assert not gate.admit(100.001)
    assert not gate.admit(100.04)
    assert gate.admit(100.1)


def test_token_bucket_allows_burst_then_rate() -> None:
    bucket = TokenBucket(rate_hz=10.0, burst=5, now_s=0.0)
    assert sum(bucket.take(0.0) for _ in range(20)) == 5
    assert sum(bucket.take(1.0) for _ in range(20)) == 5  # refilled 10, capped at 5
    assert not bucket.take(1.0)
    assert bucket.take(1.1)


def test_queue_drops_oldest_droppable_first_then_oldest() -> None:
    queue = TelemetryQueue(depth=3)
    queue.push(QueueItem("event", "e1", droppable=False))
    queue.push(QueueItem("pose", "p1", droppable=True))
    queue.push(QueueItem("pose", "p2", droppable=True))
    queue.push(QueueItem("pose", "p3", droppable=True))  # drops p1, keeps the event
    assert queue.dropped == 1
    assert [queue.pop().text for _ in range(len(queue))] == ["e1", "p2", "p3"]
    for i in range(5):
        queue.push(QueueItem("event", f"e{i}", droppable=False))
    assert [queue.pop().text for _ in range(len(queue))] == ["e2", "e3", "e4"]


def test_rate_gate_due_says_what_admit_would_and_consumes_nothing() -> None:
    asked, twin = RateGate(20.0), RateGate(20.0)
    times = [k * 0.013 for k in range(300)]
    passed = 0
    for t in times:
        due = asked.due(t)
        assert asked.due(t) == due  # asking twice changes nothing
        admitted = asked.admit(t)
        assert admitted == due
        passed += admitted
    assert passed == _admitted(twin, times)  # the same as a gate nobody asked
