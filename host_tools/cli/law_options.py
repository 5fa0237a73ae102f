"""The force-law options shared by ``sandbot model`` and ``sandbot speed``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import click

from host_tools.plant.forces import OVERRIDABLE, PRESETS, ForceLaw, make_law

F = TypeVar("F", bound=Callable[..., Any])


def law_options(func: F) -> F:
    """Add ``--law aniso|iso`` and repeatable ``--set NAME=VALUE`` (as ``law_name``, ``settings``)."""
    func = click.option(
        "--set",
        "settings",
        multiple=True,
        metavar="NAME=VALUE",
        help=f"Override a force-law parameter ({', '.join(OVERRIDABLE)}).",
    )(func)
    func = click.option(
        "--law",
        "law_name",
        type=click.Choice(sorted(PRESETS)),
        default="aniso",
        show_default=True,
        help="Penetration force law preset.",
    )(func)
    return func


def law_from_options(name: str, settings: tuple[str, ...]) -> ForceLaw:
    """The preset ``name`` with the ``--set`` overrides; a bad value is a usage error (exit 2)."""
    try:
        return make_law(name, **law_overrides(settings))
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--set") from None


def law_overrides(settings: tuple[str, ...]) -> dict[str, float]:
    """The ``--set NAME=VALUE`` items as {name: value} (not yet checked against the law)."""
    overrides: dict[str, float] = {}
    for item in settings:
        key, sep, value = item.partition("=")
        if not sep:
            raise click.BadParameter(f"{item!r} is not NAME=VALUE", param_hint="--set")
        try:
            overrides[key.strip()] = float(value)
        except ValueError:
            raise click.BadParameter(f"{value!r} is not a number", param_hint="--set") from None
    return overrides
