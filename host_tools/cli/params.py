"""Click parameter types shared by the commands.

``click.FloatRange`` lets NaN through (every comparison with NaN is false) and, without an
upper bound, infinity too; :class:`Real` rejects both, with a message that names the allowed
range, so a bad number is a usage error (exit 2) and never reaches a timeout or a frame.
:func:`hidden_alias` keeps an option's former name working for one release, out of ``--help``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any, TypeVar, cast

import click
from click.core import ParameterSource


class Real(click.ParamType):
    """A finite float in a range: ``[lo, hi]``, either end open or absent, with a unit.

    The message of a rejected value reads e.g. ``--hold must be a finite number in
    [0, 1e+06] s (got 'nan')``.
    """

    name = "float"

    def __init__(
        self,
        lo: float | None = None,
        hi: float | None = None,
        unit: str = "",
        *,
        lo_open: bool = False,
        hi_open: bool = False,
    ) -> None:
        self.lo, self.hi, self.unit = lo, hi, unit
        self.lo_open, self.hi_open = lo_open, hi_open

    def describe(self) -> str:
        """The allowed range, e.g. ``(0, 20] rad/s`` or ``>= 0 s``."""
        unit = f" {self.unit}" if self.unit else ""
        if self.lo is not None and self.hi is not None:
            left, right = "(" if self.lo_open else "[", ")" if self.hi_open else "]"
            return f"{left}{self.lo:g}, {self.hi:g}{right}{unit}"
        if self.lo is not None:
            return f"{'>' if self.lo_open else '>='} {self.lo:g}{unit}"
        if self.hi is not None:
            return f"{'<' if self.hi_open else '<='} {self.hi:g}{unit}"
        return f"any finite number{unit}"

    def phrase(self) -> str:
        """``a finite number in [0, 2] rad``, ``a finite number >= 0 s`` or ``a finite number``."""
        if self.lo is None and self.hi is None:
            return f"a finite number{f' [{self.unit}]' if self.unit else ''}"
        where = "in " if self.lo is not None and self.hi is not None else ""
        return f"a finite number {where}{self.describe()}"

    def contains(self, x: float) -> bool:
        if not math.isfinite(x):
            return False
        if self.lo is not None and (x <= self.lo if self.lo_open else x < self.lo):
            return False
        return not (self.hi is not None and (x >= self.hi if self.hi_open else x > self.hi))

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        if isinstance(value, float) and self.contains(value):
            return value
        try:
            x = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number; allowed: {self.describe()}", param, ctx)
        if not self.contains(x):
            self.fail(f"must be {self.phrase()} (got {value!r})", param, ctx)
        return x

    def __repr__(self) -> str:
        return f"Real({self.describe()})"


F = TypeVar("F", bound=Callable[..., Any])


def hidden_alias(old: str, new: str, target: str, **attrs: Any) -> Callable[[F], F]:
    """Accept ``old``, an option's former name, for one release as ``new`` (parameter
    ``target``): the same value and checks, absent from ``--help`` and shell completion.

    ``attrs`` are the alias's click attributes (its ``type``, the same as ``new``'s, so a bad
    value is refused the same way, naming the flag the user typed). Given both with
    different values is a usage error naming both.
    """
    dest = f"alias_{old.lstrip('-').replace('-', '_')}"

    def decorate(func: F) -> F:
        @functools.wraps(func)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            value = kwargs.pop(dest)
            if value is not None:
                ctx = click.get_current_context()
                given = ctx.get_parameter_source(target) == ParameterSource.COMMANDLINE
                if given and kwargs[target] != value:
                    raise click.UsageError(
                        f"{old} is the former name of {new}: give one of them, not both"
                    )
                kwargs[target] = value
            return func(*args, **kwargs)

        option = click.option(old, dest, hidden=True, default=None, **attrs)
        return cast(F, option(wrapper))

    return decorate
