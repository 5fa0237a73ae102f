"""The board's CAN-settable configuration as fields with ranges, and TOML profiles of it.

Each field is one signal of a CONFIG_* frame (``host_tools.commands``' labels); its range
and unit are the DBC's (the firmware's validation, ``docs/protocol.md``). A profile is a
flat TOML table, one ``field = value`` per line with the unit in a comment, read back with
:mod:`tomllib`; :func:`dumps` is the small writer (floats and integers only).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from host_tools import protocol as hp
from host_tools.errors import SandbotError

#: CONFIG frame -> (DBC signal -> field), in frame order
FRAMES: dict[str, dict[str, str]] = {
    "CONFIG_PD": hp.PD_LABELS,
    "CONFIG_LIMITS": hp.LIMITS_LABELS,
    "CONFIG_COMM": hp.COMM_LABELS,
}
INT_FIELDS = frozenset({"telemetry_hz", "watchdog_timeout_ms"})


class ProfileError(SandbotError, ValueError):
    """A configuration value or profile that cannot be used (the message names the range)."""


@dataclass(frozen=True)
class FieldSpec:
    name: str  # FirmwareConfig field
    frame: str  # CONFIG_PD, CONFIG_LIMITS or CONFIG_COMM
    signal: str
    lo: float
    hi: float
    unit: str

    @property
    def integer(self) -> bool:
        return self.name in INT_FIELDS

    def describe(self) -> str:
        unit = f" {self.unit}" if self.unit and self.unit != "fraction" else ""
        kind = "an integer" if self.integer else "a finite number"
        return f"{kind} in [{self.lo:g}, {self.hi:g}]{unit}"

    def check(self, raw: object) -> float:
        """``raw`` (a string or number) as this field's value; ProfileError naming the range."""
        try:
            x = float(raw)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise ProfileError(f"{self.name} must be {self.describe()} (got {raw!r})") from None
        ok = math.isfinite(x) and self.lo <= x <= self.hi and (not self.integer or x == int(x))
        if isinstance(raw, bool) or not ok:
            raise ProfileError(f"{self.name} must be {self.describe()} (got {raw!r})")
        return int(x) if self.integer else x


FIELDS: dict[str, FieldSpec] = {
    name: FieldSpec(name, frame, sig, *hp.signal_range(frame, sig))
    for frame, labels in FRAMES.items()
    for sig, name in labels.items()
}


def known() -> str:
    return ", ".join(FIELDS)


def parse_assignments(items: tuple[str, ...] | list[str]) -> dict[str, float]:
    """``["kp=2.5", "telemetry_hz=200"]`` -> checked values (ProfileError on any bad item)."""
    out: dict[str, float] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep:
            raise ProfileError(f"{item!r} is not FIELD=VALUE (fields: {known()})")
        if key not in FIELDS:
            raise ProfileError(f"unknown field {key!r}; known: {known()}")
        out[key] = FIELDS[key].check(value.strip())
    return out


def frames_touched(fields: dict[str, float]) -> list[str]:
    """The CONFIG frames that carry any of ``fields``, in frame order."""
    return [f for f in FRAMES if any(FIELDS[n].frame == f for n in fields)]


def merged(board: dict[str, float], changes: dict[str, float]) -> dict[str, float]:
    """Every field of each frame ``changes`` touches: the change, else what the board holds."""
    out: dict[str, float] = {}
    for frame in frames_touched(changes):
        for name in FRAMES[frame].values():
            if name in changes:
                out[name] = changes[name]
            elif name in board:
                out[name] = board[name]
            else:
                raise ProfileError(f"the board did not report {name}; give it too")
    return out


def dumps(values: dict[str, float], header: str = "") -> str:
    """A profile as TOML text: one line per field in frame order, the unit in a comment."""
    lines = [f"# {line}" for line in header.splitlines()]
    for frame, labels in FRAMES.items():
        lines.append(f"# {frame}")
        for name in labels.values():
            if name not in values:
                continue
            spec = FIELDS[name]
            v = values[name]
            text = str(int(v)) if spec.integer else repr(float(v))
            lines.append(f"{name} = {text}  # [{spec.unit}] {spec.lo:g}..{spec.hi:g}")
    return "\n".join(lines) + "\n"


def load(path: Path | str) -> dict[str, float]:
    """A profile's checked values (ProfileError: unreadable, unknown field or out of range)."""
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise ProfileError(f"cannot read {path}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"{path} is not valid TOML: {exc}") from None
    out: dict[str, float] = {}
    for key, value in data.items():
        if key not in FIELDS:
            raise ProfileError(f"{path}: unknown field {key!r}; known: {known()}")
        try:
            out[key] = FIELDS[key].check(value)
        except ProfileError as exc:
            raise ProfileError(f"{path}: {exc}") from None
    if not out:
        raise ProfileError(f"{path} sets no field; known: {known()}")
    return out
