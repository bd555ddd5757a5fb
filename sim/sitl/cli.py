"""``flightvf-sim``: a simulated world whose vehicles speak MAVLink 2 like PX4 SITL.

Vehicle i (system id ``sysid_base + i``, component 1) sends its API/offboard link from
local port ``14580+i`` to ``127.0.0.1:14540+i`` and its GCS link from ``18570+i`` to
``127.0.0.1:14550``, as PX4 SITL does; every host and port is an option, and a local
port of 0 binds any free port. Once the sockets are bound one line is printed on
stdout::

    FLIGHTVF-SIM READY {"vehicles": [{"sysid": 1, "api_local": ["127.0.0.1", 14580], ...}]}

and at exit ``FLIGHTVF-SIM EXIT {...}`` with link and signing counters. Examples::

    flightvf-sim paper-3d-dynamic                     # one vehicle, real time
    flightvf-sim crossing-fast -n 2 --speed 5         # two vehicles, 5x real time
    flightvf-sim --lockstep --signing-passphrase s3cret
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import sys
from pathlib import Path

from flightvf.busy_poll import DEFAULT_BOUND_S, MODES, default_mode
from sim.sitl import telemetry as tm
from sim.sitl.ardupilot import ArduPilotEndpoint
from sim.sitl.link import UdpLink
from sim.sitl.obstacle_publisher import OBSTACLE_SYSID, ObstaclePublisher
from sim.sitl.runtime import Pacing, SitlRuntime
from sim.sitl.signing import SigningKeyError, SigningPolicy, key_from_hex, key_from_passphrase
from sim.sitl.vehicle_endpoint import VehicleEndpoint

log = logging.getLogger("flightvf-sim")

READY = "FLIGHTVF-SIM READY"
EXIT = "FLIGHTVF-SIM EXIT"


def _ports(text: str | None, base: int, k: int, name: str) -> list[int]:
    if text is None:
        ports = [base + i if base else 0 for i in range(k)]
        if ports[-1] > 65535:
            raise SystemExit(f"--{name.removesuffix('s')}: {base} + {k} vehicles passes port 65535")
        return ports
    try:
        ports = [int(x) for x in text.split(",")]
    except ValueError:
        raise SystemExit(f"--{name}: need comma-separated integers, got {text!r}") from None
    if len(ports) != k or any(not 0 <= p <= 65535 for p in ports):
        raise SystemExit(f"--{name}: need {k} ports in [0, 65535], got {text!r}")
    return ports


def _pairs(items: list[str], name: str) -> dict[str, float]:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        try:
            out[key.strip()] = float(value)
        except ValueError:
            raise SystemExit(f"--{name}: need NAME=NUMBER, got {item!r}") from None
        if not sep:
            raise SystemExit(f"--{name}: need NAME=NUMBER, got {item!r}")
    return out


def _positions(text: str | None, k: int) -> list[list[float]] | None:
    if text is None:
        return None
    try:
        poses = [[float(x) for x in item.split(",")] for item in text.split(";") if item.strip()]
    except ValueError:
        raise SystemExit(f"--positions: need X,Y,Z[,YAW];..., got {text!r}") from None
    if len(poses) != k or any(len(p) not in (3, 4) for p in poses):
        raise SystemExit(f"--positions: need {k} poses of 3 or 4 numbers, got {text!r}")
    if not all(math.isfinite(v) for p in poses for v in p):
        raise SystemExit(f"--positions: need finite numbers, got {text!r}")
    return poses


def _speed(text: str) -> float | None:
    if text.lower() in ("max", "inf", "0"):
        return None
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"speed must be a number or 'max', got {text!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise argparse.ArgumentTypeError(f"speed must be > 0, got {text!r}")
    return v


def _number(low: float | None = None, *, strict: bool = True):
    """argparse type: a finite float (> low, or >= low when not strict)."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"need a number, got {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"need a finite number, got {text!r}")
        if low is not None and (v <= low if strict else v < low):
            raise argparse.ArgumentTypeError(
                f"need {'>' if strict else '>='} {low:g}, got {text!r}"
            )
        return v

    return parse


def _integer(low: int, high: int):
    """argparse type: an integer in [low, high] (ports, system ids)."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"need an integer, got {text!r}") from None
        if not low <= v <= high:
            raise argparse.ArgumentTypeError(f"need {low}..{high}, got {text!r}")
        return v

    return parse


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line naming the option, exit 2 (no usage dump, no traceback)."""

    def error(self, message: str):  # noqa: D102
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="flightvf-sim",
        description="PyBullet quadrotor world whose vehicles are MAVLink 2 systems like PX4 SITL.",
    )
    ap.add_argument("scenario", nargs="?", help="scenario TOML file or built-in name")
    ap.add_argument("-n", "--vehicles", type=int, default=1, help="number of vehicles (1)")
    ap.add_argument("--airframe", default="cf2x", help="airframe name or TOML file (cf2x)")
    ap.add_argument("--dt", type=_number(0.0), default=1.0 / 240.0, help="physics step [s] (1/240)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--spacing", type=_number(), default=0.5, help="vehicle spacing along x [m]")
    ap.add_argument(
        "--positions",
        default=None,
        metavar="X,Y,Z[,YAW];...",
        help="start pose of every vehicle (world ENU, m, rad), ';'-separated",
    )
    ap.add_argument("--gui", action="store_true", help="PyBullet GUI (default headless)")
    g = ap.add_argument_group("time")
    g.add_argument(
        "--speed",
        type=_speed,
        default=1.0,
        help="simulated/wall time ratio, or 'max' (default 1: real time)",
    )
    g.add_argument(
        "--lockstep",
        action="store_true",
        help="advance --lockstep-dt per setpoint of every streaming vehicle",
    )
    g.add_argument("--lockstep-dt", type=_number(0.0), default=0.02)
    g.add_argument(
        "--lockstep-timeout",
        type=_number(0.0),
        default=1.0,
        help="wall seconds without setpoints before running free at --speed (outside "
        "offboard control: pre-arm, take-off, the proof-of-life stream)",
    )
    g.add_argument(
        "--lockstep-offboard-timeout",
        type=_number(0.0),
        default=3.0,
        help="wall seconds the world waits for the setpoint of a vehicle in offboard control "
        "before running free (its failsafe then acts): strict lockstep while the commander "
        "flies (3)",
    )
    g.add_argument(
        "--lockstep-strict",
        choices=("offboard", "armed"),
        default="offboard",
        help="when the strict wait begins: in offboard control (default), or from arming to "
        "disarm (the take-off too, paced by the commander's hold stream)",
    )
    g.add_argument(
        "--busy-poll",
        choices=MODES,
        default=default_mode(),
        help="poll the sockets without blocking for up to --busy-poll-us after a lockstep "
        "tick before blocking in select (auto: with >= 2 CPUs, backing off when the cores "
        "are contended; default from FLIGHTVF_BUSY_POLL, else auto)",
    )
    g.add_argument(
        "--busy-poll-us",
        type=_number(0.0, strict=False),
        default=DEFAULT_BOUND_S * 1e6,
        help="the busy-poll's bound, wall microseconds after the tick's telemetry (2000)",
    )
    g.add_argument(
        "--setpoint-rate",
        type=_number(0.0),
        default=None,
        metavar="HZ",
        help="the commander's setpoint rate (Hz of vehicle time): free-running above real time, "
        "the simulator switches to lockstep at 1/HZ per setpoint when the setpoints of a "
        "vehicle in offboard control arrive at < 80 %% of it (the commander cannot follow)",
    )
    g.add_argument(
        "--duration",
        type=_number(0.0, strict=False),
        default=None,
        help="stop at this simulated time",
    )
    g.add_argument(
        "--wall-timeout", type=_number(0.0), default=None, help="stop after wall seconds"
    )
    g.add_argument("--watch-pid", type=int, default=None, help="exit when this process is gone")
    g = ap.add_argument_group("links")
    g.add_argument("--api-host", default="127.0.0.1", help="where the API link sends")
    g.add_argument(
        "--api-port", type=_integer(0, 65535), default=14540, help="API remote port base (14540+i)"
    )
    g.add_argument("--api-ports", default=None, help="explicit API remote ports, comma-separated")
    g.add_argument("--bind", default="127.0.0.1", help="local address to bind")
    g.add_argument(
        "--api-local-port", type=_integer(0, 65535), default=14580, help="API local port base"
    )
    g.add_argument("--api-local-ports", default=None, help="explicit API local ports (0: any)")
    g.add_argument("--gcs-host", default="127.0.0.1")
    g.add_argument(
        "--gcs-port", type=_integer(0, 65535), default=14550, help="GCS remote port (all vehicles)"
    )
    g.add_argument(
        "--gcs-local-port", type=_integer(0, 65535), default=18570, help="GCS local port base"
    )
    g.add_argument("--gcs-local-ports", default=None)
    g.add_argument("--no-gcs", action="store_true", help="no GCS link")
    g.add_argument("--sysid-base", type=_integer(1, 250), default=1)
    g.add_argument(
        "--rate",
        action="append",
        default=[],
        metavar="MSG=HZ",
        help="API link stream rate, e.g. ATTITUDE=20 (repeatable)",
    )
    g.add_argument("--gcs-rate", action="append", default=[], metavar="MSG=HZ")
    g = ap.add_argument_group("vehicle")
    g.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    g.add_argument("--param", action="append", default=[], metavar="NAME=VALUE")
    g.add_argument(
        "--offboard-proof-time",
        type=_number(0.0, strict=False),
        default=0.0,
        help="simulated seconds of setpoint stream before OFFBOARD is allowed "
        "(0, default: PX4's offboardCheck.cpp, one setpoint newer than COM_OF_LOSS_T "
        "suffices; 1: the stricter reading of PX4's user guide)",
    )
    g.add_argument(
        "--ready-time",
        type=_number(0.0, strict=False),
        default=1.0,
        help="simulated seconds until pre-arm checks pass",
    )
    g.add_argument(
        "--home",
        default=None,
        metavar="LAT,LON,ALT",
        help=f"geodetic world origin ({tm.DEFAULT_HOME_LAT},{tm.DEFAULT_HOME_LON},"
        f"{tm.DEFAULT_HOME_ALT})",
    )
    g = ap.add_argument_group("signing")
    g.add_argument("--signing-key", default=None, help="32-byte secret as 64 hex digits")
    g.add_argument("--signing-passphrase", default=None, help="secret = SHA-256(passphrase)")
    g.add_argument("--signing-link-id", type=_integer(0, 255), default=0)
    g = ap.add_argument_group("obstacles")
    g.add_argument("--obstacle-sysid", type=_integer(1, 255), default=OBSTACLE_SYSID)
    g.add_argument("--point-rate", type=_number(0.0), default=10.0, help="point scans per second")
    g.add_argument("--no-points", action="store_true")
    g.add_argument("--no-poses", action="store_true")
    g.add_argument("--no-obstacles", action="store_true", help="publish no observations")
    g.add_argument("--pose-rate", type=_number(0.0), default=50.0, help="rigid-body pose rate [Hz]")
    g.add_argument(
        "--pose-pos-std",
        type=_number(0.0, strict=False),
        default=0.0,
        help="pose position noise [m]",
    )
    g.add_argument(
        "--pose-yaw-std", type=_number(0.0, strict=False), default=0.0, help="pose yaw noise [rad]"
    )
    g.add_argument(
        "--pose-dropout", type=_number(0.0, strict=False), default=0.0, help="pose loss probability"
    )
    g.add_argument("--point-sensor-rate", type=_number(0.0), default=20.0, help="point scans [Hz]")
    g.add_argument(
        "--point-std", type=_number(0.0, strict=False), default=0.0, help="point noise [m]"
    )
    g.add_argument(
        "--point-dropout",
        type=_number(0.0, strict=False),
        default=0.0,
        help="point loss probability",
    )
    g.add_argument("--point-range", type=_number(0.0), default=None, help="points seen within [m]")
    g.add_argument(
        "--lidar",
        default=None,
        help="mount a lidar, KEY=VALUE,... of sim.sensors.LidarConfig (e.g. n_azimuth=720,"
        "std=0.01,dropout=0.2; 'default' for the defaults): OBSTACLE_DISTANCE (1 beam) or "
        "anonymous OBSTACLE_DISTANCE_3D (several beams)",
    )
    g.add_argument(
        "--rangefinders",
        default=None,
        help="mount single-beam rangefinders, KEY=VALUE,... of sim.sensors.RangefinderConfig "
        "(e.g. orientations=0:2:4:6:25,std=0.01; 'default': a ring of 8 and one down): "
        "DISTANCE_SENSOR",
    )
    g.add_argument(
        "--depth-camera",
        default=None,
        help="mount a depth camera, KEY=VALUE,... of sim.depth_camera.DepthCameraConfig: "
        "anonymous OBSTACLE_DISTANCE_3D",
    )
    g = ap.add_argument_group("ground truth")
    g.add_argument(
        "--truth-dir",
        default=None,
        help="write truth.csv/truth.json (true positions, distances, collisions) here at exit",
    )
    g.add_argument(
        "--tlog-dir",
        default=None,
        help="write vehicle<sysid>.tlog (both links, both directions) stamped with the "
        "vehicle clock (start time + simulated time, as SYSTEM_TIME)",
    )
    g.add_argument(
        "--truth-period", type=_number(0.0), default=0.05, help="truth.csv row period [s]"
    )
    ap.add_argument("--log-level", default="WARNING")
    return ap


def _signing(args) -> bytes | None:
    if args.signing_key and args.signing_passphrase:
        raise SystemExit("give --signing-key or --signing-passphrase, not both")
    try:
        if args.signing_key:
            return key_from_hex(args.signing_key)
        if args.signing_passphrase:
            return key_from_passphrase(args.signing_passphrase)
    except SigningKeyError as exc:
        raise SystemExit(f"signing: {exc}") from None
    return None


def _rates(defaults: dict[str, float], overrides: dict[str, float], flag: str) -> dict:
    rates = dict(defaults)
    for name, hz in overrides.items():
        if name not in rates:
            raise SystemExit(f"--{flag}: unknown stream {name!r} (one of {', '.join(rates)})")
        if not (math.isfinite(hz) and hz >= 0.0):
            raise SystemExit(f"--{flag}: {name} rate must be >= 0")
        rates[name] = hz
    return rates


def _sensor_config(cls, text: str | None, flag: str):
    if text is None:
        return None
    kw = {}
    if text.strip() not in ("", "default"):
        for item in text.split(","):
            k, sep, v = item.partition("=")
            if not sep:
                raise SystemExit(f"--{flag}: need KEY=VALUE, got {item!r}")
            parts = v.split(":")
            try:
                vals = [float(x) if "." in x or "e" in x else int(x) for x in parts]
            except ValueError:
                raise SystemExit(f"--{flag}: {k}: not a number: {v!r}") from None
            kw[k.strip()] = tuple(vals) if len(vals) > 1 else vals[0]
    try:
        return cls(**kw)
    except (TypeError, ValueError) as exc:
        raise SystemExit(f"--{flag}: {exc}") from None


def _range_sensors(args):
    from sim.depth_camera import DepthCameraConfig  # noqa: PLC0415
    from sim.sensors import LidarConfig, RangefinderConfig  # noqa: PLC0415

    return (
        _sensor_config(LidarConfig, getattr(args, "lidar", None), "lidar"),
        _sensor_config(DepthCameraConfig, getattr(args, "depth_camera", None), "depth-camera"),
        _sensor_config(RangefinderConfig, getattr(args, "rangefinders", None), "rangefinders"),
    )


def build_runtime(args) -> SitlRuntime:
    """World, links, endpoints and publishers from parsed arguments."""
    k = args.vehicles
    if not 1 <= k <= 32:
        raise SystemExit("--vehicles: 1..32")
    if args.sysid_base + k - 1 > 250:
        raise SystemExit(f"--sysid-base: {args.sysid_base} + {k} vehicles passes system id 250")
    key = _signing(args)
    api_remote = _ports(args.api_ports, args.api_port, k, "api-ports")
    api_local = _ports(args.api_local_ports, args.api_local_port, k, "api-local-ports")
    gcs_local = _ports(args.gcs_local_ports, args.gcs_local_port, k, "gcs-local-ports")
    api_rates = _rates(tm.ONBOARD_RATES, _pairs(args.rate, "rate"), "rate")
    gcs_rates = _rates(tm.NORMAL_RATES, _pairs(args.gcs_rate, "gcs-rate"), "gcs-rate")
    params = _pairs(args.param, "param")
    positions = _positions(args.positions, k)
    home = tm.Home()
    if args.home:
        try:
            lat, lon, alt = (float(x) for x in args.home.split(","))
        except ValueError:
            raise SystemExit(f"--home: need LAT,LON,ALT, got {args.home!r}") from None
        if not (
            all(math.isfinite(v) for v in (lat, lon, alt))
            and -90.0 <= lat <= 90.0
            and -180.0 <= lon <= 180.0
            and -1000.0 <= alt <= 10_000.0
        ):
            raise SystemExit(
                f"--home: need lat in [-90, 90], lon in [-180, 180], alt in [-1000, 10000] m, "
                f"got {args.home!r}"
            )
        home = tm.Home(lat, lon, alt)
    # PyBullet loads (and prints its banner) only once the arguments are known good.
    from sim.sensors import ObstacleSensing  # noqa: PLC0415
    from sim.world import World  # noqa: PLC0415

    try:
        sensing = ObstacleSensing(
            pose_rate=args.pose_rate,
            pose_pos_std=args.pose_pos_std,
            pose_yaw_std=args.pose_yaw_std,
            pose_dropout=args.pose_dropout,
            point_rate=args.point_sensor_rate,
            point_std=args.point_std,
            point_dropout=args.point_dropout,
            point_range=args.point_range,
        )
    except ValueError as exc:
        raise SystemExit(f"obstacle sensing: {exc}") from None
    lidar, depth, ranges = _range_sensors(args)
    try:
        world = World(
            args.scenario,
            n_vehicles=k,
            airframe=args.airframe,
            dt=args.dt,
            seed=args.seed,
            gui=args.gui,
            spacing=args.spacing,
            positions=positions,
            obstacle_sensing=sensing,
            lidar=lidar,
            depth_camera=depth,
            rangefinders=ranges,
        )
    except (ValueError, OSError) as exc:  # a bad scenario names its field
        raise SystemExit(str(exc).removeprefix("flightvf-sim: ")) from None
    cls = ArduPilotEndpoint if args.autopilot == "ardupilot" else VehicleEndpoint
    endpoints, publishers = [], []
    try:
        for i, vehicle in enumerate(world.vehicles):
            sysid = args.sysid_base + i
            pol = dict(secret_key=key, link_id=args.signing_link_id)
            api = UdpLink(
                f"api{i}",
                (args.bind, api_local[i]),
                (args.api_host, api_remote[i]),
                SigningPolicy(**pol),
            )
            links, rates = [api], [api_rates]
            if not args.no_gcs:
                links.append(
                    UdpLink(
                        f"gcs{i}",
                        (args.bind, gcs_local[i]),
                        (args.gcs_host, args.gcs_port),
                        SigningPolicy(**pol),
                    )
                )
                rates.append(gcs_rates)
            try:
                ep = cls(
                    vehicle,
                    index=i,
                    sysid=sysid,
                    links=links,
                    rates=rates,
                    home=home,
                    ready_time=args.ready_time,
                    params=params,
                    offboard_proof_time=args.offboard_proof_time,
                )
            except ValueError as exc:
                raise SystemExit(f"--param: {exc}") from None
            endpoints.append(ep)
            if not args.no_obstacles and (len(world.obstacles) or lidar or depth or ranges):
                publishers.append(
                    ObstaclePublisher(
                        world,
                        i,
                        api,
                        sysid=args.obstacle_sysid,
                        point_rate=args.point_rate,
                        points=not args.no_points,
                        poses=not args.no_poses,
                    )
                )
    except OSError as exc:
        world.close()
        raise SystemExit(f"cannot bind a link socket: {exc}") from None
    pacing = Pacing(
        args.speed,
        args.lockstep,
        args.lockstep_dt,
        args.lockstep_timeout,
        offboard_timeout=args.lockstep_offboard_timeout,
        setpoint_rate=args.setpoint_rate,
        strict_from=args.lockstep_strict,
        busy_poll=args.busy_poll,
        busy_poll_bound=args.busy_poll_us * 1e-6,
    )
    return SitlRuntime(world, endpoints, publishers, pacing)


def ready_info(rt: SitlRuntime) -> dict:
    out = []
    for ep in rt.endpoints:
        d = {"index": ep.index, "sysid": ep.sysid, "compid": ep.compid}
        for link in ep.links:
            kind = link.name.rstrip("0123456789")
            d[f"{kind}_local"] = list(link.local)
            d[f"{kind}_remote"] = list(link.remote) if link.remote else None
        out.append(d)
    kind = "ardupilot" if isinstance(rt.endpoints[0], ArduPilotEndpoint) else "px4"
    return {"vehicles": out, "autopilot": kind, "pid": os.getpid()}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=args.log_level.upper(),
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        rt = build_runtime(args)
    except SystemExit as exc:
        if isinstance(exc.code, str):  # a usage error found while building: exit 2
            print(f"flightvf-sim: error: {exc.code}", file=sys.stderr)
            return 2
        raise
    if args.truth_dir:
        from sim.sitl.truth import TruthRecorder  # noqa: PLC0415

        rt.truth = TruthRecorder(rt.world, args.truth_period)

    def _stop(signum, frame):
        rt.stopped = True

    tlogs = []
    if args.tlog_dir:
        from sim.sitl.tlog import VehicleTlog  # noqa: PLC0415

        try:
            Path(args.tlog_dir).mkdir(parents=True, exist_ok=True)
            for ep in rt.endpoints:
                tl = VehicleTlog(
                    Path(args.tlog_dir) / f"vehicle{ep.sysid}.tlog",
                    lambda ep=ep: ep.wall_epoch + rt.world.t,
                )
                tlogs.append(tl)
                for link in ep.links:
                    link.recorder = tl.write
        except OSError as exc:
            rt.close()
            rt.world.close()
            print(f"flightvf-sim: error: --tlog-dir: {exc}", file=sys.stderr)
            return 2

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    print(READY, json.dumps(ready_info(rt)), flush=True)
    watch = args.watch_pid
    checks = {"n": 0}

    def should_stop() -> bool:
        checks["n"] += 1
        return watch is not None and checks["n"] % 200 == 0 and not _alive(watch)

    try:
        rt.run(duration=args.duration, wall_timeout=args.wall_timeout, should_stop=should_stop)
    finally:
        # Always said (the default log level is WARNING): how the clock ran is part of
        # what a flight measured.
        print(f"flightvf-sim: {rt.pacing_summary()}", file=sys.stderr, flush=True)
        if rt.truth is not None:
            rt.truth.write(args.truth_dir)
        try:
            print(EXIT, json.dumps(rt.stats()), flush=True)
        except (BrokenPipeError, ValueError):  # the reader of stdout is gone
            pass
        for tl in tlogs:
            tl.close()
        rt.close()
        rt.world.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
