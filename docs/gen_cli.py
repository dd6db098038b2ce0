"""Write docs/cli.md from the command line itself: ``brakedist COMMAND --help`` for every command.

Run ``python docs/gen_cli.py`` after changing a command, an option or a help text;
``python docs/gen_cli.py --check`` exits 1 when docs/cli.md is stale (tests/test_docs.py
runs it), so the page cannot drift from the CLI. The help is rendered as plain text (click's
formatter, 100 columns), not Typer's rich boxes, so the page reads the same everywhere.
"""

from __future__ import annotations

import sys
from pathlib import Path

import click
import typer

from brakedist.cli import app

PAGE = Path(__file__).resolve().parent / "cli.md"
WIDTH = 100

INTRO = """\
# Command line

Every command of `brakedist`, with the help it prints. This page is generated from the
command line itself (`python docs/gen_cli.py`; a test fails when it is stale), so it says
what the installed version does.

- **Exit status**: 0 success; 2 bad input or usage, with one line on stderr naming the file
  and, where there is one, the row; 1 an internal fault (a bug: please report it).
- **`--json`** prints a command's result as strict JSON on stdout. Progress bars, Lightning's
  info lines and its model summary go to stderr, the bar only when stderr is a terminal, so
  `brakedist evaluate RUN --json | jq` reads clean JSON. `--quiet` silences the bar.
- **A missing extra** is one line, e.g. `error: this command needs torch: pip install
  'brakedist[train]'`, and exit 2.
- `brakedist --version` prints the version.
"""


def _plain(cmd: click.Command) -> click.Command:
    """The command with Typer's rich help switched off (click's plain formatter)."""
    if hasattr(cmd, "rich_markup_mode"):
        cmd.rich_markup_mode = None
    return cmd


def _help(cmd: click.Command, ctx: click.Context) -> str:
    return _plain(cmd).get_help(ctx).rstrip()


def render() -> str:
    """The page: the intro, the group's help, then every command's help in the CLI's order."""
    group = typer.main.get_command(app)
    root = click.Context(
        group, info_name="brakedist", terminal_width=WIDTH, max_content_width=WIDTH
    )
    parts = [INTRO, "## brakedist\n", "```text\n" + _help(group, root) + "\n```\n"]
    for name, cmd in group.commands.items():
        ctx = click.Context(
            cmd, info_name=name, parent=root, terminal_width=WIDTH, max_content_width=WIDTH
        )
        parts += [f"## brakedist {name}\n", "```text\n" + _help(cmd, ctx) + "\n```\n"]
    return "\n".join(parts)


def main() -> int:
    text = render()
    if "--check" in sys.argv:
        if not PAGE.is_file() or PAGE.read_text() != text:
            print(f"{PAGE} is stale: run python docs/gen_cli.py", file=sys.stderr)
            return 1
        return 0
    PAGE.write_text(text)
    print(f"wrote {PAGE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
