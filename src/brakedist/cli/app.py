"""The Typer application and the one wrapper every command goes through.

Exit status: 0 success, 2 bad input or usage (one line on stderr), 1 internal fault. A
rank of a distributed training that stops because another rank failed ends with that
rank's status (:class:`~brakedist.errors.PeerFailure`), adding a line only where the
failing rank could not print its own.

Errors the data layer did not anticipate still reach the user as one line: an ``OSError``
(a full disk, a folder that vanished) names the path and the reason, and a
``MemoryError`` says the input is too large, both with exit 2; only a genuine bug
(any other exception) is a traceback and exit 1. A usage error (an unknown option, a
missing argument, a value of the wrong type) is one ``error: ...`` line and exit 2, not
Click's boxed usage; Ctrl-C is one ``error: interrupted`` line and exit 130.
"""

from __future__ import annotations

import functools
import signal
import sys
import threading
import warnings
from collections.abc import Callable, Iterable
from typing import Any

import typer
from typer.core import TyperCommand, TyperGroup

try:  # Typer vendors its own Click from 0.2x: the exceptions its parser raises
    from typer._click import exceptions as click_errors
except ImportError:  # an older Typer on the public Click
    from click import exceptions as click_errors  # type: ignore[no-redef]

from brakedist import __version__
from brakedist.errors import BrakedistWarning, InputError, PeerFailure, excerpt, plain


class _OneLineErrors(TyperGroup):
    """The command group, whose usage errors are one ``error: ...`` line (exit 2)."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        """Run a command; a usage error is one stderr line, not Click's boxed usage."""
        if not standalone_mode:  # a caller that handles Click's exceptions itself
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        try:
            code = super().main(args, prog_name, complete_var, False, **extra)
        except click_errors.NoArgsIsHelpError as err:  # bare `brakedist`: the help
            typer.echo(err.ctx.get_help())
            sys.exit(err.exit_code)
        except click_errors.ClickException as err:
            where = ""
            ctx = getattr(err, "ctx", None)
            if ctx is not None and ctx.command_path:
                where = f" (see {ctx.command_path} --help)"
            typer.echo(f"error: {InputError(err.format_message() + where)}", err=True)
            sys.exit(err.exit_code)
        except typer.Abort:  # end of input at a prompt
            typer.echo("error: aborted", err=True)
            sys.exit(1)
        # Without standalone mode Click returns the command's value or an Exit's code.
        sys.exit(code if isinstance(code, int) else 0)


app = typer.Typer(
    cls=_OneLineErrors,
    name="brakedist",
    help="Emergency-braking distance from a quarter second of windshield accelerometer data.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"brakedist {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False,
        "--version",
        callback=_version,
        is_eager=True,
        help="Print the version and exit.",
    ),
) -> None:
    """Emergency-braking distance from a quarter second of windshield accelerometer data."""


def _show_warning(default, message, category, filename, lineno, file=None, line=None) -> None:
    """Our warnings as one ``warning: ...`` line; any other as ``default`` shows it."""
    if issubclass(category, BrakedistWarning):
        typer.echo(f"warning: {plain(' '.join(str(message).split()))}", err=True)
    else:
        default(message, category, filename, lineno, file, line)


def _os_error_line(err: OSError) -> str:
    where = f"{excerpt(str(err.filename), 160)[1:-1]}: " if err.filename else ""
    return f"error: {where}{err.strerror or type(err).__name__}"


#: A missing optional package -> the extra of pyproject.toml that installs it. A command run
#: without it says so in one line (exit 2) rather than with a traceback.
_EXTRA_OF = {
    "torch": "train",
    "lightning": "train",
    "sklearn": "train",
    "aeon": "train",
    "scipy": "runtime",
    "matplotlib": "train",
    "onnx": "export",
    "onnxscript": "export",
    "onnxruntime": "runtime",
}


class _Interrupts:
    """Whether Ctrl-C arrived while a command ran.

    Lightning catches the KeyboardInterrupt itself, shuts training down and calls
    ``exit(1)``; the flag, set by our SIGINT handler before Python raises, tells that
    exit from a genuine one, so an interrupted ``train`` exits 130 with one line too.
    """

    def __init__(self):
        self.seen = False
        self._previous = None

    def _handler(self, signum, frame):
        self.seen = True
        raise KeyboardInterrupt

    def __enter__(self):
        self.seen = False
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc):
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None
        return False


def _interrupted() -> typer.Exit:
    typer.echo("error: interrupted", err=True)
    return typer.Exit(130)


def _error_exit(err: Exception) -> typer.Exit | None:
    """The exit a command's error becomes, its line printed on stderr; None: not ours to
    explain (a missing module that no extra provides), re-raised as it is."""
    if isinstance(err, InputError):
        typer.echo(f"error: {err}", err=True)
        return typer.Exit(2)
    if isinstance(err, PeerFailure):  # another rank of a distributed training failed
        if str(err):
            typer.echo(f"error: {err}", err=True)
        return typer.Exit(err.exit_code)
    if isinstance(err, OSError):
        typer.echo(_os_error_line(err), err=True)
        return typer.Exit(2)
    if isinstance(err, ModuleNotFoundError):
        extra = _EXTRA_OF.get((err.name or "").split(".")[0])
        if extra is None:
            return None
        typer.echo(
            f"error: this command needs {err.name.split('.')[0]}: pip install 'brakedist[{extra}]'",
            err=True,
        )
        return typer.Exit(2)
    typer.echo("error: out of memory: the input is too large for this machine", err=True)
    return typer.Exit(2)  # a MemoryError


#: Choice lists an option's help names by a placeholder, ``{name}`` -> what lists them.
_CHOICES: dict[str, Callable[[], Iterable[str]]] = {}


def choices(name: str, owner: Callable[[], Iterable[str]]) -> str:
    """A placeholder for a help text that becomes ``(a | b | ...)``, as ``owner()`` lists
    them, when a help page is drawn: the owners (the model registry, the presets, the
    profiles) load torch or Lightning, which `brakedist --help` and every command that does
    not need them must not pay for.

    Args:
        name: the placeholder's name, unique.
        owner: returns the choices, in the order the help shows them.

    Returns:
        ``{name}``, to put in a help text.
    """
    _CHOICES[name] = owner
    return "{" + name + "}"


def choices_text(values: Iterable[str]) -> str:
    """``(a | b | ...)``: not "[a|b]", since the help is rendered as rich markup, which would
    eat square brackets."""
    return "(" + " | ".join(values) + ")"


class _HelpFromOwners(TyperCommand):
    """A command whose options' help names the choices their owners list (:func:`choices`),
    filled in once, when its help is first drawn."""

    def format_help(self, ctx, formatter) -> None:
        """Fill every :func:`choices` placeholder, then draw the help as Typer does."""
        for param in self.params:
            text = getattr(param, "help", None) or ""
            for name, owner in _CHOICES.items():
                if "{" + name + "}" in text:
                    text = text.replace("{" + name + "}", choices_text(owner()))
                    param.help = text
        return super().format_help(ctx, formatter)


def command(*args: Any, **kwargs: Any) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Register a command whose :class:`InputError` becomes one stderr line and exit 2, and
    whose help names its choices as their owners list them (:func:`choices`)."""
    kwargs.setdefault("cls", _HelpFromOwners)

    def decorate(fn: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(fn)
        def wrapper(*a: Any, **k: Any) -> Any:
            interrupts = _Interrupts()
            try:
                with interrupts, warnings.catch_warnings():  # restores showwarning afterwards
                    warnings.showwarning = functools.partial(_show_warning, warnings.showwarning)
                    return fn(*a, **k)
            except KeyboardInterrupt:
                raise _interrupted() from None
            except SystemExit:
                if interrupts.seen:  # a library that turned Ctrl-C into exit(1)
                    raise _interrupted() from None
                raise
            except (InputError, PeerFailure, OSError, ModuleNotFoundError, MemoryError) as err:
                exit_ = _error_exit(err)
                if exit_ is None:
                    raise
                raise exit_ from None

        return app.command(*args, **kwargs)(wrapper)

    return decorate
