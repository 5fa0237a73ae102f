"""Schedulers that call one control tick (``step()``) after another.

- ``LockstepScheduler``: back-to-back, as fast as the machine allows. Simulated time is the
  only time; used by tests, sweeps and the HIL rig.
- ``RealTimeScheduler``: tick k is due at ``k * tick_us`` after the start on the wall clock.
  It sleeps until a tick is due; a tick found already overdue runs at once, without sleeping
  (caught up), so a slow tick or a scheduling hiccup is made good by running the backlog
  back-to-back and simulated time does not fall behind the wall clock for good.

Both stop cleanly between two ticks when their ``stop_event`` (a ``threading.Event``) is set,
from any thread; a stopped scheduler stays stopped until the event is cleared. The wall
clock and the sleep function are injected, so tests drive them with a fake clock.

Timing figures are integer microseconds relative to the start of the run:
lateness of a tick = (wall time when it starts) - (time it was due).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from firmware.board.timer import US_PER_S, validate_tick_us


@dataclass(frozen=True)
class RunReport:
    """What one ``run`` did. Times in integer microseconds.

    ticks_run: ticks executed; ticks_caught_up: of those, ticks that were already overdue and
    ran without sleeping; max_lateness_us: worst start lateness of a tick; final_drift_us:
    lateness of the last tick run (how far the emulator's time trailed the wall clock at the
    end; 0 for lockstep); resyncs: times the schedule was re-anchored because the backlog
    exceeded ``max_lag_us``; wall_us / sim_us: wall time taken / simulated time covered;
    stopped: True when the stop event ended the run early.
    """

    ticks_run: int
    ticks_caught_up: int
    max_lateness_us: int
    final_drift_us: int
    resyncs: int
    wall_us: int
    sim_us: int
    stopped: bool

    @property
    def realtime_factor(self) -> float:
        """Simulated time per wall time (inf if no wall time elapsed)."""
        return self.sim_us / self.wall_us if self.wall_us > 0 else float("inf")


def _check_n_ticks(n_ticks: int) -> int:
    if not isinstance(n_ticks, int) or isinstance(n_ticks, bool) or n_ticks < 0:
        raise ValueError(f"n_ticks must be an integer >= 0 (got {n_ticks!r})")
    return n_ticks


def _ticks_for(seconds: float, tick_us: int) -> int:
    if not (isinstance(seconds, int | float) and 0 <= seconds < 1e7):
        raise ValueError(f"seconds must be in [0, 1e7) s (got {seconds!r})")
    return round(seconds * US_PER_S / tick_us)


class _Scheduler:
    """``step`` runs one tick (``batch`` None) or, with ``batch`` = B, ``step(n)`` runs n <= B
    ticks in one call (an event-driven emulator: one kernel call for many ticks)."""

    def __init__(
        self,
        step: Callable[..., object],
        tick_us: int,
        clock: Callable[[], float],
        stop_event: threading.Event | None,
        batch: int | None = None,
    ) -> None:
        if not callable(step):
            raise TypeError("step must be a callable")
        if batch is not None and (not isinstance(batch, int) or batch < 1):
            raise ValueError(f"batch must be None or an integer >= 1 (got {batch!r})")
        self.step = step
        self.batch = batch
        self.tick_us: int = validate_tick_us(tick_us)
        self.clock = clock
        self.stop_event: threading.Event = (
            stop_event if stop_event is not None else threading.Event()
        )

    def stop(self) -> None:
        """Ask a running ``run`` to return after the current tick (thread-safe)."""
        self.stop_event.set()

    def run_for(self, seconds: float) -> RunReport:
        """Run ``round(seconds / tick)`` ticks of simulated time."""
        return self.run(_ticks_for(seconds, self.tick_us))

    def run(self, n_ticks: int) -> RunReport:  # pragma: no cover - overridden
        raise NotImplementedError


class LockstepScheduler(_Scheduler):
    """Run ``step`` back-to-back; ``clock`` only measures the wall time taken."""

    def __init__(
        self,
        step: Callable[..., object],
        tick_us: int,
        clock: Callable[[], float] = time.perf_counter,
        stop_event: threading.Event | None = None,
        batch: int | None = None,
    ) -> None:
        super().__init__(step, tick_us, clock, stop_event, batch)

    def run(self, n_ticks: int) -> RunReport:
        """Run ``n_ticks`` ticks (fewer if stopped)."""
        _check_n_ticks(n_ticks)
        step = self.step
        is_set = self.stop_event.is_set
        start = self.clock()
        done = 0
        stopped = False
        while done < n_ticks:
            if is_set():
                stopped = True
                break
            if self.batch is None:
                step()
                done += 1
            else:
                n = min(self.batch, n_ticks - done)
                step(n)
                done += n
        wall_us = round((self.clock() - start) * US_PER_S)
        return RunReport(
            ticks_run=done,
            ticks_caught_up=0,
            max_lateness_us=0,
            final_drift_us=0,
            resyncs=0,
            wall_us=wall_us,
            sim_us=done * self.tick_us,
            stopped=stopped,
        )


class RealTimeScheduler(_Scheduler):
    """Run ``step`` paced to the wall clock ``clock`` (seconds, monotonic).

    ``sleep(seconds)`` waits; ``max_lag_us`` (None = never) bounds the backlog: when a tick is
    found more than that late, the schedule is re-anchored at "now" (counted in ``resyncs``)
    instead of running the whole backlog, e.g. after the process was suspended. With
    ``batch``, all the ticks already due run in one ``step(n)`` call. ``on_late(late_us)`` is
    called the moment lateness exceeds ``late_warn_us``, once per episode (again only after
    lateness has fallen back below a tenth of it).
    """

    def __init__(
        self,
        step: Callable[..., object],
        tick_us: int,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], object] = time.sleep,
        stop_event: threading.Event | None = None,
        max_lag_us: int | None = None,
        batch: int | None = None,
        late_warn_us: int | None = None,
        on_late: Callable[[int], None] | None = None,
    ) -> None:
        super().__init__(step, tick_us, clock, stop_event, batch)
        self.late_warn_us = late_warn_us
        self.on_late = on_late
        if max_lag_us is not None and (
            not isinstance(max_lag_us, int) or isinstance(max_lag_us, bool) or max_lag_us < tick_us
        ):
            raise ValueError(f"max_lag_us must be None or an integer >= tick_us ({tick_us} us)")
        self.sleep = sleep
        self.max_lag_us = max_lag_us

    def run(self, n_ticks: int) -> RunReport:
        """Run ``n_ticks`` ticks paced to the wall clock (fewer if stopped)."""
        _check_n_ticks(n_ticks)
        step, clock, sleep, tick_us = self.step, self.clock, self.sleep, self.tick_us
        is_set = self.stop_event.is_set
        start = clock()
        anchor_us = 0  # wall time [us since start] at which tick `k - anchor_tick` is due
        anchor_tick = 0
        done = caught_up = resyncs = 0
        max_late = 0
        late = 0
        stopped = False
        warned = False
        k = 0
        while k < n_ticks:
            if is_set():
                stopped = True
                break
            due_us = anchor_us + (k - anchor_tick) * tick_us
            now_us = round((clock() - start) * US_PER_S)
            if now_us < due_us:
                # a sleep may wake a microsecond early; a few retries, never an endless loop
                for _ in range(4):
                    sleep((due_us - now_us) / US_PER_S)
                    now_us = round((clock() - start) * US_PER_S)
                    if now_us >= due_us:
                        break
            elif now_us > due_us:
                if self.max_lag_us is not None and now_us - due_us > self.max_lag_us:
                    max_late = max(max_late, now_us - due_us)  # report the stall itself
                    anchor_us, anchor_tick = now_us, k
                    due_us = now_us
                    resyncs += 1
                else:
                    caught_up += 1
            late = now_us - due_us
            if late > max_late:
                max_late = late
            n = 1
            if self.batch is not None:  # every tick already due, in one call
                n = max(1, min(self.batch, n_ticks - k, late // tick_us + 1))
                step(n)
            else:
                step()
            if self.late_warn_us is not None:
                if late > self.late_warn_us and not warned:
                    warned = True
                    if self.on_late is not None:
                        self.on_late(late)
                elif late < self.late_warn_us // 10:
                    warned = False
            done += n
            k += n
            caught_up += n - 1
        wall_us = round((clock() - start) * US_PER_S)
        return RunReport(
            ticks_run=done,
            ticks_caught_up=caught_up,
            max_lateness_us=max_late,
            final_drift_us=late if done else 0,
            resyncs=resyncs,
            wall_us=wall_us,
            sim_us=done * tick_us,
            stopped=stopped,
        )
