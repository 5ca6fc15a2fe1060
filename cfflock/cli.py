"""The `cfflock` command. User mistakes print one line and exit 2; they never show a traceback."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from cfflock import __version__
from cfflock.errors import EXIT_ABORTED, EXIT_LOG_INCOMPLETE, EXIT_OK, EXIT_USAGE, UsageError


def _die(msg: str) -> int:
    print(f"cfflock: error: {msg}", file=sys.stderr)
    return EXIT_USAGE


def _parse_faults(items: list[str] | None) -> list[Any]:
    """`--fault` options in the one fault grammar (cfflock.vocab), typed as the mission's FaultSpec."""
    from cfflock.mission import FaultSpec
    from cfflock.vocab import parse_fault

    out = []
    for spec in items or []:
        f = parse_fault(spec)
        out.append(FaultSpec(kind=f.kind, t=f.t, drone=f.drone, **f.fields))
    return out


COMPILING_NOTICE = ("cfflock: compiling its numba kernels (the first run after an install or an upgrade: about "
                    "30 s on 2 cores; later runs load them from the cache in about a second)")


def with_notice(fn: Any, after_s: float, text: str) -> Any:
    """fn(), and `text` on stderr first if numba's cache misses a kernel (it will compile: a silent minute looks
    like a hang); nothing on a warm cache, however long a busy machine takes. Where the cache cannot be read,
    `text` once fn() has run for `after_s`."""
    import threading

    from cfflock import kernel_cache

    state = kernel_cache.cold()
    if state is not None:
        if state:
            print(text, file=sys.stderr, flush=True)
            kernel_cache.warm_up()  # two processes side by side: half the wait on 2 cores
        return fn()
    timer = threading.Timer(after_s, lambda: print(text, file=sys.stderr, flush=True))
    timer.daemon = True
    timer.start()
    try:
        return fn()
    finally:
        timer.cancel()


def _code_policy(args: argparse.Namespace, overrides: dict[str, Any], named_only: str) -> str:
    """A controller that is a module or a file runs code: imported when the user said so (--allow-code, or
    naming it on the command line: --controller, --set controller.type), else `named_only` (check: "name",
    sim/fly: "refuse"), never on the mission file's word alone (docs/controllers.md, Security)."""
    said = getattr(args, "allow_code", False) or getattr(args, "controller", None) or "controller.type" in overrides
    return "import" if said else named_only


def _load(args: argparse.Namespace, named_only: str = "refuse", **kw: Any):
    from cfflock.mission.overrides import parse_overrides

    overrides = parse_overrides(getattr(args, "set", None))
    code = _code_policy(args, overrides, named_only)

    def load() -> Any:
        from cfflock.mission import load_mission  # with the schema: the controllers' kernels, 20 s on a cold cache

        return load_mission(args.mission, overrides=overrides, code=code, **kw)

    return with_notice(load, 2.0, COMPILING_NOTICE)


ALLOW_CODE_HELP = ("import the controller the mission file names when it is a module or a .py file (that runs "
                   "its code; built-ins and installed plug-ins need no flag)")
def cmd_check(args: argparse.Namespace) -> int:
    from cfflock.mission.report import print_check
    from cfflock.terminal import console

    m = _load(args, named_only="name")  # first: the schema's import compiles kernels on a cold cache
    print_check(m, console())
    return 0


def _print_result(res: Any, as_json: bool) -> None:
    if as_json:
        print(json.dumps(res.to_json(), sort_keys=True))
        return
    from rich.markup import escape
    from rich.table import Table

    from cfflock.terminal import console

    con = console()
    j = res.to_json()
    con.print(f"[bold]outcome: {res.outcome}[/bold]" + (f" — {res.reason}" if res.reason else ""), soft_wrap=True)
    tab = Table(box=None)
    tab.add_column("metric")
    tab.add_column("worst in window", justify="right")
    tab.add_column("violating ticks", justify="right")

    def f(x: Any) -> str:
        return "—" if x is None else f"{x:.3f} m"

    from cfflock.vocab import METRIC_RULES

    for r in METRIC_RULES:
        tab.add_row(r.summary_key.replace("_", " ", 1), f(j[r.summary_key]), str(j["violations"][r.threshold]))
    con.print(tab)
    if j.get("flight_truth"):  # over the whole flight, take-off and landing included
        pair = j.get("flight_min_pair_m")
        who = " and ".join(j.get("flight_min_pair_drones") or [])
        con.print(f"whole flight ({j['flight_truth']}): closest airborne pair "
                  + ("—" if pair is None else f"{pair:.3f} m ({who} at {j['flight_min_pair_t']:.1f} s)")
                  + f"; deepest fence excursion {f(j.get('flight_max_fence_excursion_m'))}"
                  + ("" if j.get("flight_max_obstacle_excursion_m") is None else
                     f"; deepest obstacle excursion {f(j['flight_max_obstacle_excursion_m'])}"), soft_wrap=True)
    from cfflock.log.render import events_table, fates_table, window_words

    con.print(f"{window_words(j['window'], j['mission_time_s'])}; {j['ticks']} ticks, {j['missed_ticks']} missed, "
              f"{j['late_ticks']} late; mission {j['mission_time_s']:.1f} s in {j['wall_time_s']:.2f} s wall "
              f"({j['realtime_factor']:.1f}× real time)")
    if (fates := fates_table(res.fates)) is not None:
        con.print(fates)
    if res.events:
        con.print(events_table(res.events, limit=12))
    if res.log_path:
        why = escape(res.log_problem or "records dropped")
        con.print(f"log: {escape(res.log_path)}" + ("" if res.log_complete else f"  [red](incomplete: {why})[/red]"))
    if res.log_note:
        con.print(f"[yellow]{res.log_note}[/yellow]", soft_wrap=True)


def _check_log_dir(path: str) -> None:
    """Refuse an unwritable --log-dir before take-off, not after the flight when the log cannot be kept."""
    import tempfile
    from pathlib import Path

    d = Path(path)
    try:
        d.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=d, prefix=".cfflock-probe-"):
            pass
    except FileExistsError:
        raise UsageError(f"--log-dir {path}: is a file, expected a directory (or --no-log)") from None
    except OSError as exc:
        raise UsageError(f"--log-dir {path}: cannot write a log there ({exc.strerror or exc}); "
                         "give another directory or --no-log") from None


def _flight_session() -> Any:
    from cfflock.flight import session  # compiles (or loads from cache) every kernel of a flight: ~50 s cold

    return session


#: faults that act on the ground station, not on a drone
GROUND_STATION_FAULTS = ("loop_stall", "controller_exception")


def _run(args: argparse.Namespace, mode: str) -> int:
    session = with_notice(_flight_session, 2.0, COMPILING_NOTICE)  # first: the schema below imports kernels too
    from cfflock.mission.schema import MAX_DRONES

    if args.seed is not None and not 0 <= args.seed < 2**32:
        raise UsageError(f"--seed {args.seed}: expected an integer from 0 to {2**32 - 1}")
    if getattr(args, "drones", None) is not None and not 1 <= args.drones <= MAX_DRONES:
        raise UsageError(f"--drones {args.drones}: expected a flock size from 1 to {MAX_DRONES}")
    kw: dict[str, Any] = {"seed": args.seed}
    if mode == "sim":
        kw.update(drones=args.drones, controller=args.controller, llc=args.llc)
    faults = _parse_faults(getattr(args, "fault", None))
    m = _load(args, **kw)
    if faults and mode == "real":
        # the ground station's own faults may be rehearsed against the virtual fleet (scripts/real_load.py),
        # never against drones that can hurt someone
        virtual = all(d.uri.startswith("udp://") for d in m.drones)
        if not virtual or any(f.kind not in GROUND_STATION_FAULTS for f in faults):
            raise UsageError("--fault needs --mock: faults are injected into simulated drones only (on real "
                             "radios: loop_stall and controller_exception against udp:// virtual drones)")
    ids = [d.id for d in m.drones]
    for spec, f in zip(args.fault or [], faults, strict=True):
        if f.drone is not None and f.drone not in ids:
            raise UsageError(f"--fault {spec!r}: no drone {f.drone!r} in {m.name}; ids: {', '.join(ids[:12])}"
                             + (" ..." if len(ids) > 12 else ""))
    if not args.no_log:
        _check_log_dir(args.log_dir)
    server = None
    if args.live is not None:  # serving before take-off: a viewer can connect during preflight
        from cfflock.log.live import LiveServer, parse_address

        server = LiveServer(*parse_address(args.live), name=f"cfflock {m.name}")
        print(f"live view: {server.url} (Foxglove: Open connection, Foxglove WebSocket; layout "
              "docs/foxglove-layout.json)" + (", paced to real time" if mode == "sim" else ""),
              file=sys.stderr, flush=True)
    live = None
    as_json = bool(getattr(args, "json", False))  # stdout carries the one JSON object; the rest goes to stderr
    opts = session.RunOptions(mode=mode, log_dir=None if args.no_log else args.log_dir, faults=faults,
                      handle_sigint=mode != "sim" or server is not None, live=server)  # sim --live: real time
    if mode != "sim":
        from cfflock.radio.preflight import render
        from cfflock.terminal import console

        def on_preflight(report: Any) -> None:
            (live.console if live is not None else console(stderr=as_json)).print(render(report))

        opts.on_preflight = on_preflight
    if mode != "sim" and not args.no_dashboard and not as_json and sys.stdout.isatty():
        from rich.live import Live

        from cfflock.dashboard import render_frame

        live = Live(auto_refresh=False, transient=False)
        live.start()

        def on_frame(frame: dict[str, Any]) -> None:
            live.update(render_frame(frame), refresh=True)

        opts.on_frame = on_frame
    elif mode != "sim" and not args.no_dashboard:
        def on_frame(frame: dict[str, Any]) -> None:  # not a terminal: one line a second
            if int(frame["t"] * 4) % 4 == 0:
                mm = frame["metrics"] or {}
                print(f"t={frame['t']:6.1f}s phase={frame['phase']} dist_min={mm.get('dist_min', float('nan')):.2f}",
                      flush=True, file=sys.stderr if as_json else sys.stdout)

        opts.on_frame = on_frame
    try:
        res = session.run_mission(m, opts)
    finally:
        if live is not None:
            live.stop()
    _print_result(res, as_json)
    from cfflock.vocab import OUTCOMES

    code = OUTCOMES[res.outcome]
    if res.log_path and not res.log_complete and code in (EXIT_OK, EXIT_ABORTED):
        return EXIT_LOG_INCOMPLETE  # a fallen or lost drone's code comes first
    return code


def cmd_fly(args: argparse.Namespace) -> int:
    if not args.mock:
        from cfflock.radio.base import RadioUnavailable

        try:
            return _run(args, "real")
        except RadioUnavailable as exc:
            return _die(f"{exc} (use --mock for a dry run on simulated drones)")
    return _run(args, "mock")


def cmd_sim(args: argparse.Namespace) -> int:
    return _run(args, "sim")


def cmd_replay(args: argparse.Namespace) -> int:
    from cfflock.log.command import replay_command

    return replay_command(args)


def controller_name(text: str) -> str:
    """`--controller`: a registered name (cfflock.controllers_registry) or a module:Name that loads."""
    from cfflock import controllers_registry

    try:
        controllers_registry.lookup(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


class _Parser(argparse.ArgumentParser):
    """argparse that reports a bad command line as one line (its usage is one `--help` away)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"cfflock: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="cfflock", description="Fly a Crazyflie flock with Spatial Predictive Control.")
    p.add_argument("--version", action="version", version=f"cfflock {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    c = sub.add_parser("check", help="validate a mission file and print its summary")
    c.add_argument("mission")
    c.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a mission key (dotted path)")
    c.add_argument("--allow-code", action="store_true", help=ALLOW_CODE_HELP)
    c.set_defaults(func=cmd_check)

    def common(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("mission", help="mission YAML file")
        sp.add_argument("--seed", type=int, help="simulation seed (default: the mission's)")
        sp.add_argument("--log-dir", default="logs", help="where the MCAP log goes (default: logs/)")
        sp.add_argument("--no-log", action="store_true", help="do not record an MCAP log")
        sp.add_argument("--fault", action="append", metavar="SPEC",
                        help="inject a fault, e.g. link_drop@20:cf03:duration=2 (simulated drones only)")
        sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a mission key (dotted path)")
        sp.add_argument("--live", nargs="?", const="127.0.0.1:8765", metavar="[HOST:]PORT",
                        help="serve the run to Foxglove over WebSocket (default 127.0.0.1:8765; sim: paced to "
                             "real time); docs/logging.md")
        sp.add_argument("--allow-code", action="store_true", help=ALLOW_CODE_HELP)
        sp.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout (the "
                        "preflight table and status lines go to stderr)")

    f = sub.add_parser("fly", help="fly a mission in real time (real Crazyflies, or --mock)")
    common(f)
    f.add_argument("--mock", action="store_true", help="dry run on the mock radio (simulated drones, real time)")
    f.add_argument("--no-dashboard", action="store_true", help="no live dashboard (for scripts)")
    f.set_defaults(func=cmd_fly)

    s = sub.add_parser("sim", help="simulate a mission as fast as possible (deterministic)")
    common(s)
    s.add_argument("--drones", type=int, help="flock size (missions with a flock: generator)")
    s.add_argument("--controller", type=controller_name, metavar="NAME",
                   help="controller: spc, pfc, reynolds, olfati, an installed plug-in, or package.module:Name / "
                        "path/to/file.py:Name (docs/controllers.md)")
    s.add_argument("--llc", choices=["A", "B"])
    s.set_defaults(func=cmd_sim, no_dashboard=True)

    r = sub.add_parser("replay", help="summarise logs: a directory (table of runs) or one MCAP file")
    r.add_argument("target", help="a log directory or an .mcap / .mcap.part file")
    r.add_argument("--json", action="store_true")
    r.add_argument("--plot", metavar="OUT.png")
    r.add_argument("--watch", action="store_true", help="play the flight back with the dashboard")
    r.add_argument("--speed", type=float, default=1.0)
    r.add_argument("--repair", metavar="OUT.mcap", help="write an indexed copy of an unfinished log")
    r.set_defaults(func=cmd_replay)

    # registered explicitly: an import error in one fails the command loudly instead of hiding it
    from cfflock.lab.bench_cli import register as register_bench
    from cfflock.sim.vcf.cli import register as register_vcf

    register_vcf(sub)
    register_bench(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version and bad command lines (one line, exit 2)
        return int(exc.code or 0)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    try:
        return int(args.func(args) or 0)
    except UsageError as exc:  # MissionError and LogError too: a user mistake is one line, exit 2
        return _die(str(exc))
    except KeyboardInterrupt:
        print("cfflock: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # `python -m cfflock.cli`: run the imported module's main so exceptions match
    from cfflock.cli import main as _main

    sys.exit(_main())
