"""Integer-microsecond time base of the emulated MCU.

The board has one clock: a count of whole microseconds since boot, advanced by exactly one
control-tick period per tick. No float time exists anywhere in the emulator, so two runs with
the same inputs see the same timestamps on any machine.

The control tick is configurable from 250 Hz to 10 kHz. Its period must be a whole number of
microseconds, so the rate must divide 1 000 000 (1 kHz -> 1000 us, 250 Hz -> 4000 us,
10 kHz -> 100 us, but not 3 kHz).
"""

from __future__ import annotations

US_PER_S = 1_000_000
TICK_HZ_MIN = 250  # [Hz] slowest control tick
TICK_HZ_MAX = 10_000  # [Hz] fastest control tick
TICK_US_MIN = US_PER_S // TICK_HZ_MAX  # [us] 100
TICK_US_MAX = US_PER_S // TICK_HZ_MIN  # [us] 4000
DEFAULT_TICK_HZ = 1_000
DEFAULT_TICK_US = US_PER_S // DEFAULT_TICK_HZ  # [us] 1000


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def tick_us_from_hz(tick_hz: int) -> int:
    """Tick period [us] of a control-tick rate ``tick_hz`` [Hz].

    Raises ValueError unless ``tick_hz`` is an integer in [250, 10000] that divides 1 000 000.
    """
    if not _is_int(tick_hz):
        raise ValueError(f"tick_hz must be an integer in [{TICK_HZ_MIN}, {TICK_HZ_MAX}] Hz")
    if not TICK_HZ_MIN <= tick_hz <= TICK_HZ_MAX:
        raise ValueError(f"tick_hz must be in [{TICK_HZ_MIN}, {TICK_HZ_MAX}] Hz (got {tick_hz})")
    if US_PER_S % tick_hz:
        raise ValueError(
            f"tick_hz must divide 1000000 so the period is a whole number of us (got {tick_hz})"
        )
    return US_PER_S // tick_hz


def validate_tick_us(tick_us: int) -> int:
    """Return ``tick_us`` [us] if it is a valid control-tick period, else raise ValueError.

    Valid: an integer in [100, 4000] us (10 kHz .. 250 Hz) that divides 1 000 000, so that the
    tick rate is a whole number of hertz.
    """
    if not _is_int(tick_us):
        raise ValueError(f"tick_us must be an integer in [{TICK_US_MIN}, {TICK_US_MAX}] us")
    if not TICK_US_MIN <= tick_us <= TICK_US_MAX:
        raise ValueError(
            f"tick_us must be in [{TICK_US_MIN}, {TICK_US_MAX}] us "
            f"(10 kHz .. 250 Hz; got {tick_us})"
        )
    if US_PER_S % tick_us:
        raise ValueError(
            f"tick_us must divide 1000000 so the tick rate is a whole number of Hz (got {tick_us})"
        )
    return tick_us


class Timer:
    """Free-running microsecond counter advanced one tick at a time.

    ``now_us`` is a Python int (it never wraps; a 32-bit MCU timer would, but nothing in the
    emulator needs to see that). ``ticks`` counts the ticks since boot.
    """

    __slots__ = ("tick_us", "now_us", "ticks")

    def __init__(self, tick_us: int = DEFAULT_TICK_US) -> None:
        self.tick_us: int = validate_tick_us(tick_us)
        self.now_us: int = 0
        self.ticks: int = 0

    @property
    def tick_hz(self) -> int:
        """Control-tick rate [Hz]."""
        return US_PER_S // self.tick_us

    @property
    def tick_s(self) -> float:
        """Tick period [s], for the physics (never used by the firmware)."""
        return self.tick_us / US_PER_S

    def advance(self, n_ticks: int = 1) -> int:
        """Advance by ``n_ticks`` ticks; return the new time [us since boot]."""
        self.ticks += n_ticks
        self.now_us += n_ticks * self.tick_us
        return self.now_us

    def reset(self) -> None:
        """Back to boot: time 0, no ticks."""
        self.now_us = 0
        self.ticks = 0
