"""Where the CLI's words go: rich on a terminal, plain full-width text everywhere else.

Off a terminal (a pipe, a file, a CI log, a script reading the output) rich would lay everything out for 80
columns: tables five lines a drone, headers cut to `batte…`, words split across lines. A reader there wants each
row on one line and each word whole, without colour codes, so off a terminal the console is wide enough for
any row, does not wrap soft text and prints no styles. A width asked for in COLUMNS is kept (a script that
wants 80 columns says so).
"""

from __future__ import annotations

import os
import sys

from rich.console import Console

#: columns off a terminal: wider than any table cfflock prints (a row of a 1000-drone table is ~150)
PLAIN_WIDTH = 1000


def console(stderr: bool = False) -> Console:
    """The console for stdout (or stderr): rich when it is a terminal, plain and full-width when not."""
    stream = sys.stderr if stderr else sys.stdout
    if stream.isatty():
        return Console(stderr=stderr, highlight=False)
    cols = os.environ.get("COLUMNS", "")
    if cols.isdigit() and int(cols) > 0:
        return Console(stderr=stderr, highlight=False, width=int(cols), no_color=True, color_system=None, emoji=False)
    return Console(stderr=stderr, highlight=False, width=PLAIN_WIDTH, soft_wrap=True, no_color=True,
                   color_system=None, emoji=False)
