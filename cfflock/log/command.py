"""``cfflock replay``, the command: a directory gives the run table, a file its summary (``--json``,
``--plot``, ``--watch``, ``--repair``). cfflock/cli.py owns the arguments and calls :func:`replay_command`.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from cfflock.log.playback import frames
from cfflock.log.render import render_run_table, render_summary, simple_frame
from cfflock.log.repair import repair
from cfflock.log.schema import finite_json
from cfflock.log.summary import list_runs, summarize


def replay_command(args) -> int:
    """``cfflock replay``: args has target, json, plot, watch, speed, repair. Returns the exit code; an
    unreadable input raises LogError (the CLI prints it as one line, exit 2)."""
    from rich.console import Console

    con = Console()
    try:
        target = Path(args.target)
        if target.is_dir():
            runs = list_runs(target)
            if getattr(args, "json", False):
                print(json.dumps(finite_json([r.as_dict() for r in runs]), indent=1))
            else:
                con.print(render_run_table(runs))
            return 0
        if getattr(args, "repair", None):
            res = repair(target, args.repair)
            msg = f"repaired: {res['messages']} messages written to {res['out']}"
            if res["stopped_at"]:
                msg += f" (source ends in damage: {res['stopped_at']})"
            con.print(msg)
            return 0
        s = summarize(target)
        if s.get("recovered"):
            print(s["note"], file=sys.stderr)
        if getattr(args, "json", False):
            print(json.dumps(finite_json(s), indent=1))
        elif not getattr(args, "watch", False):
            con.print(render_summary(s))
        if getattr(args, "plot", None):
            from cfflock.log.plots import plot  # matplotlib only when asked for

            plot(target, args.plot)
            con.print(f"plot written to {args.plot}")
        if getattr(args, "watch", False):
            _watch(target, float(getattr(args, "speed", 1.0) or 1.0), con)
        return 0
    except KeyboardInterrupt:
        return 130


def _watch(path: Path, speed: float, con) -> None:
    from rich.live import Live

    from cfflock.dashboard import render_frame

    t0_wall = time.monotonic()
    t0 = None
    with Live(console=con, refresh_per_second=20, transient=False) as live:
        for fr in frames(path):
            if t0 is None:
                t0 = fr["t"]
            delay = (fr["t"] - t0) / max(speed, 1e-6) - (time.monotonic() - t0_wall)
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.05:
                continue  # behind: skip rendering this frame
            try:
                live.update(render_frame(fr))
            except Exception:  # a frame of an old or damaged log the dashboard cannot draw
                live.update(simple_frame(fr))


__all__ = ["replay_command"]
