"""`cfflock vcf`: serve N virtual Crazyflies until SIGINT/SIGTERM (docs/vcf.md, "Command line").

`register(sub)` adds the subcommand to the `cfflock` parser; user mistakes raise `cfflock.errors.UsageError`,
which `cfflock.cli.main` turns into one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from typing import Any

import numpy as np

from cfflock.errors import UsageError
from cfflock.sim.llc import LLC_MODELS
from cfflock.sim.vcf.crtp import PLATFORMS
from cfflock.sim.vcf.defaults import DEFAULT_BASE_PORT, DEFAULT_COUNT, DEFAULT_HOST, default_fleet, is_loopback
from cfflock.sim.vcf.logblocks import LINK_TIMEOUT_S
from cfflock.vocab import VCF_FAULT_KINDS, FaultText, parse_fault

FAULT_EXAMPLE = "link_drop@10:cf03 or packet_loss@5:rate=0.3,duration=2"


def parse_faults(specs: list[str] | None) -> list[FaultText]:
    """Every `--fault` option in the one fault grammar (`cfflock.vocab.parse_fault`), vcf kinds only."""
    return [parse_fault(s, kinds=VCF_FAULT_KINDS, example=FAULT_EXAMPLE, option="--fault") for s in specs or []]


def cmd_vcf(args: argparse.Namespace) -> int:
    from cfflock.sim.vcf.server import VirtualFleet  # the fleet's compiled kernels: loaded by this command only

    if not args.allow_remote and not is_loopback(args.host):
        raise UsageError(f"--host {args.host} is not loopback; add --allow-remote to serve other machines")
    names = None
    mission = None
    if args.mission:
        from cfflock.mission import load_mission
        from cfflock.sim.fleet import build_fleet

        mission = load_mission(args.mission, llc=args.llc, seed=args.seed)
        count = args.count if args.count is not None else mission.n
        if count != mission.n:
            raise UsageError(f"--count {count} but mission {mission.name} has {mission.n} drones")
        seed = mission.spec.sim.seed if args.seed is None else args.seed
        fleet = build_fleet(mission, np.random.default_rng(seed))
        if args.noise == "none":
            fleet.sensor = None
        names = [d.id for d in mission.drones]
        udp = [d.uri for d in mission.drones if d.uri.startswith("udp://")]
        if args.base_port is None and len(udp) == mission.n:
            args.base_port = int(udp[0].rsplit(":", 1)[1])
    else:
        count = args.count if args.count is not None else DEFAULT_COUNT
        seed = args.seed if args.seed is not None else 0
        fleet = default_fleet(count, llc=args.llc or "A", noise=args.noise or "lps", seed=seed)
    if args.base_port is None:
        args.base_port = DEFAULT_BASE_PORT
    faults = parse_faults(args.fault)
    try:
        vf = VirtualFleet(count, args.base_port, args.host, fleet, names=names, allow_remote=args.allow_remote,
                          seed=seed, link_timeout_s=None if args.link_timeout <= 0 else args.link_timeout,
                          verbose=not args.quiet, platform=args.platform, truth_log=args.truth_log)
        for f in faults:
            if f.drone is not None:
                vf.drone_index(f.drone)
        vf.start()
    except (OSError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    if mission is not None and [d.uri for d in mission.drones] != vf.uris:
        print(f"vcf: warning: the mission's URIs are not {vf.uris[0]}...; `cfflock fly` will not find these drones",
              file=sys.stderr)
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        for f in faults:
            vf.inject(f.drone, f.kind, at=f.t, duration=f.fields.get("duration"),
                      magnitude=f.fields.get("magnitude", 0.0), rate=f.fields.get("rate", 0.0))
        for d, uri in zip(vf.drones, vf.uris, strict=True):
            print(f"{d.name} {uri}")
        if vf.truth_port is not None:
            print(f"truth udp://{args.host}:{vf.truth_port}")
        print("ready", flush=True)
        stop.wait(args.duration)
    finally:
        vf.stop()
        for s, h in old.items():
            signal.signal(s, h)
    rx, tx = sum(d.rx for d in vf.drones), sum(d.tx for d in vf.drones)
    print(f"vcf: stopped after {vf.uptime():.1f} s; {rx} packets in, {tx} out", file=sys.stderr)
    return 0


def register(sub: Any) -> None:
    """Add `cfflock vcf` to the CLI's subparsers."""
    v = sub.add_parser("vcf", help="run virtual Crazyflies that real cflib connects to over udp://")
    v.add_argument("--count", type=int, help="number of drones (default: the mission's, else 9)")
    v.add_argument("--base-port", type=int,
                   help="drone i listens on base+i (default: the mission's udp:// ports, else 19850)")
    v.add_argument("--host", default=DEFAULT_HOST, help="bind address (loopback unless --allow-remote)")
    v.add_argument("--allow-remote", action="store_true", help="allow a non-loopback --host")
    v.add_argument("--mission", help="spawn at this mission's initial positions with its sim settings")
    v.add_argument("--llc", choices=sorted(LLC_MODELS), help="LLC model (default: the mission's, else A)")
    v.add_argument("--seed", type=int, help="simulation seed (default: the mission's, else 0)")
    v.add_argument("--noise", choices=["lps", "none"], help="estimate error (default: the mission's, else lps)")
    v.add_argument("--fault", action="append", metavar="SPEC",
                   help="kind@t[:drone][:key=value,...]: link_drop, silent_link, latency_spike (magnitude s), "
                        "packet_loss (rate); e.g. link_drop@10:cf03, silent_link@5:cf01:duration=3")
    v.add_argument("--duration", type=float, help="exit after this many seconds (default: until SIGINT/SIGTERM)")
    v.add_argument("--link-timeout", type=float, default=LINK_TIMEOUT_S,
                   help="reset a drone's log blocks after this long without packets (firmware: 1 s; 0 = never)")
    v.add_argument("--platform", choices=sorted(PLATFORMS), default="cf21",
                   help="cf21 (brushed CF2.1, arms itself), cf21bl (CF2.1 Brushless) or bolt: these need an "
                        "arming request before the motors may run")
    v.add_argument("--truth-log", metavar="PATH", help="also write the ground truth (50 Hz JSON lines) here")
    v.add_argument("--quiet", action="store_true", help="do not print faults and mode changes on stderr")
    v.set_defaults(func=cmd_vcf)
