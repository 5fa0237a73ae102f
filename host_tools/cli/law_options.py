"""The ground options shared by ``model``, ``sweep``, ``optimize``, ``speed`` and ``plot``.

One name for one concept: the ground under the legs is ``--terrain`` everywhere (as in
``sandbot emulate`` and the pytest marker's ``terrain=``), its value the penetration
force-law preset (``aniso``, ``iso``) or, where legs in the air make sense (``sweep``,
``emulate``), ``none``. ``--law`` is its former name, kept for one release as a hidden alias.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, overload

import click

from host_tools.cli.params import hidden_alias
from host_tools.plant.forces import OVERRIDABLE, PRESETS, ForceLaw, make_law

F = TypeVar("F", bound=Callable[..., Any])

#: the grounds with a force law (the presets), and "legs in the air"
TERRAINS: tuple[str, ...] = tuple(sorted(PRESETS))
NO_TERRAIN = "none"
TERRAINS_OR_NONE: tuple[str, ...] = (*TERRAINS, NO_TERRAIN)
DEFAULT_TERRAIN = "aniso"
TERRAIN_HELP = "Ground under the legs: the penetration force-law preset"


@overload
def law_options(func: F) -> F: ...
@overload
def law_options(*, allow_none: bool = False) -> Callable[[F], F]: ...
def law_options(func: F | None = None, *, allow_none: bool = False) -> Any:
    """Add ``--terrain aniso|iso`` (``|none`` with ``allow_none``) and repeatable ``--set
    NAME=VALUE`` (parameters ``law_name``, ``settings``); ``--law`` is a hidden alias of
    ``--terrain``. Use as ``@law_options`` or ``@law_options(allow_none=True)``."""

    def decorate(f: F) -> F:
        choices = TERRAINS_OR_NONE if allow_none else TERRAINS
        terrain_help = TERRAIN_HELP + (
            " (none: legs in the air, the no-load bench; the model column then uses "
            f"{DEFAULT_TERRAIN})."
            if allow_none
            else "."
        )
        f = click.option(
            "--set",
            "settings",
            multiple=True,
            metavar="NAME=VALUE",
            help=f"Override a force-law parameter ({', '.join(OVERRIDABLE)}).",
        )(f)
        f = hidden_alias("--law", "--terrain", "law_name", type=click.Choice(choices))(f)
        f = click.option(
            "--terrain",
            "law_name",
            type=click.Choice(choices),
            default=DEFAULT_TERRAIN,
            show_default=True,
            help=terrain_help,
        )(f)
        return f

    return decorate if func is None else decorate(func)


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
