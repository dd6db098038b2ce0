"""Command-line interface: thin commands over the Python API.

Each group of commands lives in its own module and registers itself on import.
"""

from __future__ import annotations

import importlib

from brakedist.cli.app import app

# Command modules, imported for their registrations (order = order in --help).
_MODULES = (
    "data_cmds",
    "learn_cmds",
    "deploy_cmds",
    "stream_cmds",
    "report_cmds",
    "diagnose_cmds",
)
for _name in _MODULES:
    importlib.import_module(f"brakedist.cli.{_name}")


def main() -> None:
    """Console-script entry point."""
    app()


__all__ = ["app", "main"]
