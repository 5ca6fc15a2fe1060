"""``cfflock replay``, the command: a directory gives the run table, a file its summary (``--json``,
``--plot``, ``--watch``, ``--repair``). cfflock/cli.py owns the arguments and calls :func:`replay_command`.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from cfflock.errors import EXIT_LOG_INCOMPLETE, EXIT_OK
from cfflock.log.playback import frames
from cfflock.log.render import render_run_table, render_summary, simple_frame
from cfflock.log.repair import repair
from cfflock.log.schema import finite_json
from cfflock.log.summary import list_runs, summarize


def replay_command(args) -> int:
    """``cfflock replay``: args has target, json, plot, watch, speed, repair. Returns the exit code: 0 for an
    intact, complete log; 3 (EXIT_LOG_INCOMPLETE) when anything is missing or doubted: a damaged or unfinished
    log (read as far as it goes, the report says what is missing), a log the recorder dropped records from, a
    directory holding such or unreadable files, a repaired copy of a damaged log. An unreadable input raises
    LogError (the CLI prints it as one line, exit 2)."""
    from cfflock.terminal import console

    con = console()
    try:
        target = Path(args.target)
        if target.is_dir():
            runs = list_runs(target)
            if getattr(args, "json", False):
                print(json.dumps(finite_json([r.as_dict() for r in runs]), indent=1))
            else:
                con.print(render_run_table(runs, width=con.width))
            whole = all(r.error is None and r.damage is None and r.complete for r in runs)
            return EXIT_OK if whole else EXIT_LOG_INCOMPLETE
        if getattr(args, "repair", None):
            return _repair(target, args.repair, con)
        s = summarize(target)
        if s.get("recovered") or s.get("damage"):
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
            growing = target.name.endswith(".part")
            _watch(target, float(getattr(args, "speed", 1.0) or 1.0), con, follow_it=growing)
            final = target.with_name(target.name.removesuffix(".part"))
            if growing and not target.exists() and final.exists():  # followed to the end: judge what it became
                s = summarize(final)
        return EXIT_LOG_INCOMPLETE if s.get("damage") or not s.get("log_complete") else EXIT_OK
    except KeyboardInterrupt:
        return 130


def _repair(target: Path, out: str, con) -> int:
    """``--repair OUT``: 0 when the source was intact (the copy is whole), 3 when it was damaged (the copy holds
    what was readable and records what was not); nothing readable is a LogError (exit 2, no file written)."""
    from rich.text import Text

    res = repair(target, out)
    lines = [f"repaired: {res['messages']} messages written to {res['out']}"]
    if res["damaged"]:
        lines.append("the source is damaged; the copy lacks what could not be read "
                     "(recorded in its cfflock_repair metadata, replay reports it):")
        lines += [f"  {p}" for p in res["problems"] + res["doubts"]]
        lines += [f"  messages lost: {k} {n}" for k, n in sorted(res["missing_messages"].items())]
    con.print(Text("\n".join(lines)))
    return EXIT_LOG_INCOMPLETE if res["damaged"] else EXIT_OK


def _watch(path: Path, speed: float, con, follow_it: bool = False) -> None:
    """Play the frames back at `speed`; a log still being written (`.part`) is followed until the flight ends."""
    from rich.live import Live

    from cfflock.dashboard import render_frame
    from cfflock.log.playback import follow

    def draw(live, fr) -> None:
        try:
            live.update(render_frame(fr))
        except Exception:  # a frame of an old or damaged log the dashboard cannot draw
            live.update(simple_frame(fr))

    if follow_it:  # live: each look at the growing file shows its newest tick
        with Live(console=con, refresh_per_second=20, transient=False) as live:
            for batch in follow(path):
                draw(live, batch[-1])
        return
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
            draw(live, fr)


__all__ = ["replay_command"]
