"""Lockstep and real-time schedulers, driven by a fake clock (no wall-clock asserts)."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from firmware.board.board import Board
from firmware.board.scheduler import LockstepScheduler, RealTimeScheduler


class FakeClock:
    """A wall clock in integer microseconds; ``sleep`` and ticks advance it explicitly."""

    def __init__(self) -> None:
        self.now_us = 0
        self.sleeps_us: list[int] = []

    def clock(self) -> float:
        return self.now_us / 1_000_000

    def sleep(self, seconds: float) -> None:
        slept = round(seconds * 1_000_000)
        assert slept > 0
        self.sleeps_us.append(slept)
        self.now_us += slept


class ScriptedStep:
    """A tick that costs ``cost_us(k)`` of fake wall time and records when it started."""

    def __init__(self, fake: FakeClock, cost_us: dict[int, int] | int = 0) -> None:
        self.fake = fake
        self.cost_us = cost_us
        self.starts_us: list[int] = []

    def __call__(self) -> None:
        k = len(self.starts_us)
        self.starts_us.append(self.fake.now_us)
        cost = self.cost_us if isinstance(self.cost_us, int) else self.cost_us.get(k, 0)
        self.fake.now_us += cost


def realtime(fake: FakeClock, step: ScriptedStep, tick_us: int = 1000, **kw: object):
    return RealTimeScheduler(step, tick_us, clock=fake.clock, sleep=fake.sleep, **kw)  # type: ignore[arg-type]


def test_on_time_ticks_start_exactly_on_schedule() -> None:
    fake = FakeClock()
    step = ScriptedStep(fake, cost_us=200)
    report = realtime(fake, step).run(50)
    assert step.starts_us == [1000 * k for k in range(50)]
    assert fake.sleeps_us == [800] * 49  # sleeps only the remainder of each tick
    assert report.ticks_run == 50 and report.ticks_caught_up == 0
    assert report.max_lateness_us == 0 and report.final_drift_us == 0
    assert report.sim_us == 50_000 and report.wall_us == 49_200
    assert not report.stopped


def test_one_slow_tick_is_caught_up_back_to_back() -> None:
    fake = FakeClock()
    step = ScriptedStep(fake, cost_us={10: 3500})  # tick 10 overruns by 2.5 periods
    report = realtime(fake, step).run(30)
    # ticks 11, 12, 13 (due at 11, 12, 13 ms) all start at 13.5 ms, then pacing resumes
    assert step.starts_us[11:14] == [13_500] * 3
    assert step.starts_us[14:] == [1000 * k for k in range(14, 30)]
    assert report.ticks_caught_up == 3
    assert report.max_lateness_us == 2500
    assert report.final_drift_us == 0  # the backlog was made good
    assert report.sim_us == 30_000


def test_persistent_overload_reports_growing_drift() -> None:
    fake = FakeClock()
    step = ScriptedStep(fake, cost_us=1500)  # every tick costs 1.5 periods
    report = realtime(fake, step).run(20)
    assert fake.sleeps_us == []
    assert report.ticks_caught_up == 19  # all but the first were overdue
    assert report.final_drift_us == 19 * 500
    assert report.max_lateness_us == 19 * 500
    assert report.realtime_factor == pytest.approx(20_000 / 30_000)


def test_backlog_beyond_max_lag_resyncs_instead_of_bursting() -> None:
    fake = FakeClock()
    step = ScriptedStep(fake, cost_us={5: 50_000})  # a 50 ms stall (e.g. a suspended process)
    report = realtime(fake, step, max_lag_us=10_000).run(20)
    assert report.resyncs == 1
    assert report.ticks_caught_up == 0
    # after the stall the schedule restarts from the moment it was noticed
    assert step.starts_us[6:] == [55_000 + 1000 * k for k in range(14)]
    assert report.max_lateness_us == 49_000  # the stall is still reported
    assert report.final_drift_us == 0


def test_run_for_converts_seconds_to_ticks() -> None:
    fake = FakeClock()
    step = ScriptedStep(fake)
    report = realtime(fake, step, tick_us=4000).run_for(0.1)
    assert report.ticks_run == 25 and report.sim_us == 100_000
    lock = LockstepScheduler(ScriptedStep(fake), 100, clock=fake.clock)
    assert lock.run_for(0.0123).ticks_run == 123


def test_lockstep_runs_back_to_back_and_measures_wall_time() -> None:
    fake = FakeClock()
    step = ScriptedStep(fake, cost_us=10)
    report = LockstepScheduler(step, 1000, clock=fake.clock).run(100)
    assert step.starts_us == [10 * k for k in range(100)]  # no pacing
    assert report.ticks_run == 100 and report.wall_us == 1000 and report.sim_us == 100_000
    assert report.realtime_factor == pytest.approx(100.0)


@pytest.mark.parametrize("kind", ["lockstep", "realtime"])
def test_stop_event_ends_the_run_between_ticks(kind: str) -> None:
    fake = FakeClock()
    stop = threading.Event()

    def step() -> None:
        fake.now_us += 100
        calls.append(1)
        if len(calls) == 7:
            stop.set()

    calls: list[int] = []
    if kind == "lockstep":
        sched: LockstepScheduler | RealTimeScheduler = LockstepScheduler(
            step, 1000, clock=fake.clock, stop_event=stop
        )
    else:
        sched = RealTimeScheduler(step, 1000, clock=fake.clock, sleep=fake.sleep, stop_event=stop)
    report = sched.run(1000)
    assert report.ticks_run == 7 and report.stopped and len(calls) == 7
    assert sched.run(5).ticks_run == 0  # stays stopped until the event is cleared
    stop.clear()
    assert sched.run(5).ticks_run == 5


def test_real_time_run_stops_from_another_thread() -> None:
    board = Board(1)
    pwm = np.zeros((1, 6), dtype=np.int64)
    ticks = threading.Semaphore(0)

    def step() -> None:
        board.step(pwm)
        ticks.release()

    sched = RealTimeScheduler(step, 1000)
    result: list[object] = []
    worker = threading.Thread(target=lambda: result.append(sched.run(10**9)))
    worker.start()
    try:
        for _ in range(5):
            assert ticks.acquire(timeout=10.0)
    finally:
        sched.stop()
        worker.join(timeout=10.0)
    assert not worker.is_alive()
    report = result[0]
    assert report.stopped and report.ticks_run >= 5  # type: ignore[attr-defined]
    assert board.now_us == 1000 * report.ticks_run  # type: ignore[attr-defined]


def test_scheduler_arguments_are_validated() -> None:
    with pytest.raises(ValueError, match="tick_us"):
        LockstepScheduler(lambda: None, 3000)
    with pytest.raises(ValueError, match="n_ticks"):
        LockstepScheduler(lambda: None, 1000).run(-1)
    with pytest.raises(ValueError, match="max_lag_us"):
        RealTimeScheduler(lambda: None, 1000, max_lag_us=500)
    with pytest.raises(ValueError, match="seconds"):
        RealTimeScheduler(lambda: None, 1000).run_for(-1.0)
    with pytest.raises(TypeError, match="callable"):
        LockstepScheduler(None, 1000)  # type: ignore[arg-type]


class ScriptedBatch:
    """A batch step ``step(n)``: records (start, n) and costs ``cost_us(call)`` of fake time."""

    def __init__(self, fake: FakeClock, cost_us: dict[int, int]) -> None:
        self.fake = fake
        self.cost_us = cost_us
        self.calls: list[tuple[int, int]] = []

    def __call__(self, n: int) -> None:
        self.fake.now_us += self.cost_us.get(len(self.calls), 0)
        self.calls.append((self.fake.now_us, n))


def test_batch_runs_every_overdue_tick_in_one_call_and_warns_once_per_episode() -> None:
    fake = FakeClock()
    # calls 5 and 20 stall the loop 25 ms each: two episodes of being > 10 ms behind
    step = ScriptedBatch(fake, cost_us={5: 25_000, 20: 25_000})
    warnings: list[int] = []
    sched = RealTimeScheduler(
        step, 1000, clock=fake.clock, sleep=fake.sleep, batch=100,
        late_warn_us=10_000, on_late=warnings.append,
    )  # fmt: skip
    report = sched.run(200)
    assert sum(n for _, n in step.calls) == report.ticks_run == 200
    # after each stall the ~25 overdue ticks go in one call, not one call per tick
    assert max(n for _, n in step.calls) >= 20
    assert len(warnings) == 2 and all(w > 10_000 for w in warnings)
    assert report.final_drift_us == 0 and report.resyncs == 0


def test_lockstep_batch_splits_the_run_into_calls_of_at_most_batch_ticks() -> None:
    calls: list[int] = []
    report = LockstepScheduler(calls.append, 1000, batch=64).run(200)
    assert calls == [64, 64, 64, 8] and report.ticks_run == 200
