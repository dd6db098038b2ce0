"""The Typer application and the one wrapper every command goes through.

Exit status: 0 success, 2 bad input or usage (one line on stderr), 1 internal fault.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import typer

from brakedist.errors import InputError

app = typer.Typer(
    name="brakedist",
    help="Emergency-braking distance from a quarter second of windshield accelerometer data.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


def command(*args: Any, **kwargs: Any) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Register a command whose :class:`InputError` becomes one stderr line and exit 2."""

    def decorate(fn: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(fn)
        def wrapper(*a: Any, **k: Any) -> Any:
            try:
                return fn(*a, **k)
            except InputError as err:
                typer.echo(f"error: {err}", err=True)
                raise typer.Exit(2) from None

        return app.command(*args, **kwargs)(wrapper)

    return decorate
