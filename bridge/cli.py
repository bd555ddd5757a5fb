"""``flightvf-commander``: fly a mission through MAVLink; ``flightvf-commander plot RUN_DIR``.

Exit codes: 0 mission done and landed (also after Ctrl-C/SIGTERM, once landed),
1 internal error, 2 bad command line or mission file, 3 no vehicle / link lost,
4 the vehicle refused a step (arm, mode, takeoff), 5 landing not confirmed.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from bridge.connection import FLAVOURS, signing_key
from flightvf.busy_poll import DEFAULT_BOUND_S, MODES, default_mode

DEFAULT_CONNECT = "udpin:0.0.0.0:14540"


def _mission_arg(text: str) -> Path:
    p = Path(text)
    if p.exists() or p.suffix == ".toml":
        return p
    from bridge.mission import builtin_mission_path

    shipped = builtin_mission_path(text)
    return shipped if shipped.exists() else p


def _check_options(args: argparse.Namespace) -> str | None:
    """The first bad option as one line for stderr (exit 2), or None."""
    from bridge.mission import connection_error

    if not (math.isfinite(args.rate) and 0 < args.rate <= 1000):
        return f"--rate: must be a finite number in (0, 1000] Hz, got {args.rate!r}"
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        return f"--duration: must be a finite number > 0 (vehicle seconds), got {args.duration!r}"
    if not (math.isfinite(args.busy_poll_us) and args.busy_poll_us >= 0):
        return f"--busy-poll-us: must be a finite number >= 0, got {args.busy_poll_us!r}"
    why = connection_error(args.connect)
    if why:
        return f"--connect: {why}"
    return None


def fly_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="flightvf-commander",
        description="Fly the safe vector field on a PX4 or ArduPilot vehicle over MAVLink. "
        "`flightvf-commander plot RUN_DIR` turns a run directory into PNGs; "
        "`flightvf-commander check MISSION` validates a mission file.",
    )
    ap.add_argument("mission", help="mission file (TOML), or the name of a shipped mission")
    ap.add_argument(
        "--connect",
        default=DEFAULT_CONNECT,
        help=f"pymavlink connection string (default {DEFAULT_CONNECT}, PX4's offboard port)",
    )
    ap.add_argument(
        "--autopilot", choices=FLAVOURS, default=None, help="override the heartbeat's autopilot"
    )
    ap.add_argument("--rate", type=float, default=50.0, help="setpoint rate, Hz of vehicle time")
    ap.add_argument(
        "--signing-key", default=None, help="MAVLink 2 signing: 64 hex digits, or a passphrase"
    )
    ap.add_argument(
        "--allow-unsigned",
        action="store_true",
        help="with --signing-key, still accept unsigned incoming messages",
    )
    ap.add_argument(
        "--log-dir", default=None, help="run directory (.tlog, ticks.csv, summary.json)"
    )
    ap.add_argument("--duration", type=float, default=None, help="override the mission's duration")
    ap.add_argument("--quiet", action="store_true", help="no progress messages on stdout")
    ap.add_argument(
        "--busy-poll",
        choices=MODES,
        default=default_mode(),
        help="poll the links without blocking for up to --busy-poll-us after a setpoint "
        "before blocking in select (auto: with >= 2 CPUs, backing off when the cores are "
        "contended; default from FLIGHTVF_BUSY_POLL, else auto)",
    )
    ap.add_argument(
        "--busy-poll-us",
        type=float,
        default=DEFAULT_BOUND_S * 1e6,
        help="the busy-poll's bound, wall microseconds after the setpoint went out (2000)",
    )
    return ap


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "plot":
        from bridge.plot import main as plot_main

        return plot_main(argv[1:])
    if argv and argv[0] == "check":
        return _check(argv[1:])
    args = fly_parser().parse_args(argv)
    usage = _check_options(args)
    if usage:
        print(usage, file=sys.stderr)
        return 2
    from bridge.commander import EXIT_USAGE, Commander, Options
    from bridge.mission import MissionError, load_mission

    try:
        mission = load_mission(_mission_arg(args.mission))
    except MissionError as exc:
        print(f"mission error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.duration is not None:
        mission.duration = args.duration
    try:
        key = signing_key(args.signing_key) if args.signing_key is not None else None
    except ValueError as exc:
        print(str(exc), file=sys.stderr)
        return EXIT_USAGE
    opts = Options(
        connect=args.connect,
        autopilot=args.autopilot,
        rate=args.rate,
        signing_key=key,
        allow_unsigned=args.allow_unsigned,
        log_dir=args.log_dir,
        quiet=args.quiet,
        busy_poll=args.busy_poll,
        busy_poll_bound=args.busy_poll_us * 1e-6,
    )
    try:
        commander = Commander(mission, opts)
    except (ValueError, OSError) as exc:
        print(f"cannot start: {exc}", file=sys.stderr)
        return EXIT_USAGE
    return commander.run()


def _check(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="flightvf-commander check")
    ap.add_argument("missions", nargs="+")
    args = ap.parse_args(argv)
    from bridge.envelope import envelope_lines, mission_envelope
    from bridge.mission import MissionError, load_mission

    code = 0
    for name in args.missions:
        try:
            m = load_mission(_mission_arg(name))
        except MissionError as exc:
            print(f"mission error: {exc}", file=sys.stderr)
            code = 2
            continue
        print(
            f"{name}: ok ({m.name}, scenario {m.scenario.name}, {m.dimension}-D, "
            f"{len(m.vehicles)} vehicle(s), obstacles {m.obstacle_source})"
        )
        env = mission_envelope(m)
        for line in envelope_lines(m, env):
            print(f"  {line}")
        if not env.inside:
            code = max(code, 1)
    return code


if __name__ == "__main__":
    sys.exit(main())
