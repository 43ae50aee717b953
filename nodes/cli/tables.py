"""How the CLI prints its tables: with rich's markup off, so that a header's "[mm]" or a row's "[s]" is a unit
and not one of rich's style tags (a bracket opening on a lowercase letter is one to rich, and is dropped)."""

from __future__ import annotations

from rich.console import Console
from rich.table import Table


def show_table(table: Table, width: int | None = None, width_off_terminal: int | None = None) -> None:
    """Print table at width (None: the terminal's); width_off_terminal: the width for a file or a pipe, where a
    log should not wrap the table."""
    out = Console(width=width, markup=False)
    if width_off_terminal is not None and not out.is_terminal:
        out = Console(width=width_off_terminal, markup=False)
    out.print(table)
