"""Per-tick compute of the commander: state in -> setpoint out, with 1 000 obstacle points.

One tick, as ``bridge.controller.Commander.tick`` does it, without the network:

  1. parse a LOCAL_POSITION_NED datagram and run the telemetry handler (NED -> world);
  2. obstacle estimate at t from the tracker (1 000 point tracks), or exact sampling;
  3. F(p, t) (flightvf.safe_field with all terms) -> bounded velocity;
  4. encode + pack SET_POSITION_TARGET_LOCAL_NED.

Also timed apart: ingesting one frame of 1 000 OBSTACLE_DISTANCE_3D messages
(parse, dispatch, one batched tracker update) -- that work happens once per
observation frame, not per tick -- and a lockstep scan of ``--scan-points`` (390, the
paper-3d-dynamic lidar-like point scan) through the commander's own path: the scan's
datagram decoded at once (``decode_point_datagram``), ``_point_batch``, the tracker.

    .venv/bin/python bench/bench_commander.py [--ticks 2000] [--points 1000]
    .venv/bin/python bench/bench_commander.py --flight 60   # + a real-time SITL flight
    .venv/bin/python bench/bench_commander.py --cold 300    # + ticks with cold caches

``--flight S`` flies the paper's 3-D dynamic scenario for S seconds in the real
simulator at real time (speed 1) with the commander process at --rate, and prints
the ticks, the missed ticks and the achieved setpoint rate from its summary.
"""

from __future__ import annotations

import argparse
import gc
import time

import numpy as np

from bridge.connection import mavlink, split_obstacle_points
from bridge.controller import FieldController
from bridge.mission import loads_mission
from bridge.obstacles import MavlinkObstacles
from bridge.offboard import Setpoint, encode_setpoint
from flightvf.frames import enu_to_ned


class _FastSink:
    """A Link stand-in for the fast path (registers the point handler only)."""

    point_gate = None
    drop_points = False

    def on(self, mtype, h) -> None:
        pass

    def on_obstacle_point(self, h) -> None:
        pass


class _Sink:
    """Stands in for a Link: collects handlers, packs what is sent."""

    def __init__(self) -> None:
        self.handlers: dict[str, list] = {}
        self.mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=191)

    def on(self, mtype, h) -> None:
        self.handlers.setdefault(mtype, []).append(h)

    def dispatch(self, msg) -> None:
        for h in self.handlers.get(msg.get_type(), ()):
            h(msg)


def _sphere_points(n_points: int, center: np.ndarray, radius: float) -> np.ndarray:
    """Fibonacci sphere: n_points well spread surface points."""
    k = np.arange(n_points) + 0.5
    phi = np.arccos(1 - 2 * k / n_points)
    theta = np.pi * (1 + 5**0.5) * k
    d = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)
    return center + radius * d


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ticks", type=int, default=2000)
    ap.add_argument("--points", type=int, default=1000)
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--flight", type=float, default=None, help="also fly S s of SITL at 1x")
    ap.add_argument("--cold", type=int, default=0, help="also N ticks each after 9 ms asleep")
    ap.add_argument("--scan-points", type=int, default=390, help="points of the scan path")
    args = ap.parse_args()

    mission = loads_mission(
        'scenario = "paper-3d-dynamic"\n[obstacles]\nsource = "mavlink"\n', "bench.toml"
    )
    ctl = FieldController(mission)
    sink = _Sink()
    obs = MavlinkObstacles(3, [], tracker={"sigma": 0.01, "q": 1.0}, use="points")
    obs.attach(sink, np.zeros(3))
    from bridge.telemetry import Telemetry

    tel = Telemetry(sink, 1, "px4")  # type: ignore[arg-type]
    enc_v = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    enc_o = mavlink.MAVLink(None, srcSystem=200, srcComponent=196)
    rx = mavlink.MAVLink(None)

    center0 = np.array([1.0, 0.0, 1.0])
    body = _sphere_points(args.points, np.zeros(3), 0.25)
    dt = 1.0 / args.rate

    def frame(t: float) -> float:
        """One observation frame of all points; returns its wall time (s)."""
        pts = body + center0 + np.array([0.0, 0.0, 0.5 * np.sin(t / 4)])
        ned = enu_to_ned(pts)
        bufs = [
            enc_o.obstacle_distance_3d_encode(
                int(t * 1e3), 0, mavlink.MAV_FRAME_LOCAL_NED, i, *ned[i], 0.0, 50.0
            ).pack(enc_o)
            for i in range(len(pts))
        ]
        w0 = time.perf_counter()
        for b in bufs:
            sink.dispatch(rx.parse_char(b))
        obs.flush()
        return time.perf_counter() - w0

    fast_obs = MavlinkObstacles(3, [], tracker={"sigma": 0.01, "q": 1.0}, use="points")
    fast_obs.attach(_FastSink(), np.zeros(3))

    def fast_frame(t: float) -> float:
        """The same frame through the commander's fast path: datagrams of 20 frames."""
        pts = body + center0 + np.array([0.0, 0.0, 0.5 * np.sin(t / 4)])
        ned = enu_to_ned(pts)
        frames_ = [
            bytes(
                enc_o.obstacle_distance_3d_encode(
                    int(t * 1e3), 0, mavlink.MAV_FRAME_LOCAL_NED, i, *ned[i], 0.0, 50.0
                ).pack(enc_o)
            )
            for i in range(len(pts))
        ]
        grams = [b"".join(frames_[k : k + 20]) for k in range(0, len(frames_), 20)]
        w0 = time.perf_counter()
        for g in grams:
            points, _rest = split_obstacle_points(g, gate=fast_obs._want_scan)
            for p in points:
                fast_obs._point_tuple(p, 0)
        fast_obs.flush()
        return time.perf_counter() - w0

    fast = [fast_frame(k / 30.0) for k in range(100)]
    scan = scan_path(args.scan_points, body_seed=3)

    # Warm the tracks up (a few frames), then alternate ticks and frames at 30 Hz of data.
    t = 0.0
    for _ in range(5):
        frame(t)
        t += 1.0 / 30.0
    ticks, frames, cpu = [], [], []
    # Garbage collections, and how many began inside a tick (is the p99 the collector's?)
    gc_runs = {"all": 0, "in_tick": 0, "in": False}

    def _gc_seen(phase: str, info: dict) -> None:
        if phase == "start":
            gc_runs["all"] += 1
            gc_runs["in_tick"] += gc_runs["in"]

    gc.callbacks.append(_gc_seen)
    # per tick: state in, estimate, compute, setpoint out (wall s), and whether a frame
    # came just before (then the estimate is a new one, not the cached extrapolation)
    stages: list[tuple[float, float, float, float, bool]] = []
    next_frame = t
    p = np.array([-1.0, 0.3, 1.0])
    cold_rows: list[tuple[float, ...]] = []
    for k in range(args.ticks + args.cold):
        cold = k >= args.ticks
        fresh = t >= next_frame
        if fresh:
            frames.append(frame(t))
            next_frame += 1.0 / 30.0
        # The vehicle approaches the obstacle and goes round it (positions along a circle).
        ang = 2 * np.pi * k / args.ticks
        p = np.array([np.cos(ang), np.sin(ang), 1.0])
        pn = enu_to_ned(p)
        buf = enc_v.local_position_ned_encode(int(t * 1e3), *pn, 0.0, 0.0, 0.0).pack(enc_v)

        if cold:
            # Off the CPU for 9 ms, as between two ticks on a busy machine: other processes
            # run and the caches go cold, which is what the slowest ticks look like.
            time.sleep(0.009)
        gc_runs["in"] = True
        w0 = time.perf_counter()
        c0 = time.thread_time()
        sink.dispatch(rx.parse_char(buf))
        st = tel.state
        w1 = time.perf_counter()
        pts, vel, _age = obs.estimate(t)
        w2 = time.perf_counter()
        # The commander's call (bridge.phases.follow): the measured velocity for the
        # vehicle margin, the state's age, the tracker's covariance.
        out = ctl.compute(t, st.pos, pts, vel, st.vel, 0.0, obs.position_cov)
        w3 = time.perf_counter()
        assert out.error is None, out.error  # a tick that failed would time the error path
        v = out.velocity
        encode_setpoint(sink, 1, 1, int(t * 1e3), Setpoint(v, 0.0)).pack(sink.mav)
        w4 = time.perf_counter()
        c4 = time.thread_time()
        gc_runs["in"] = False
        if cold:
            cold_rows.append((w4 - w0, c4 - c0, w1 - w0, w2 - w1, w3 - w2, w4 - w3))
        else:
            ticks.append(w4 - w0)
            cpu.append(c4 - c0)
            stages.append((w1 - w0, w2 - w1, w3 - w2, w4 - w3, fresh))
        assert len(pts) == args.points
        t += dt

    gc.callbacks.remove(_gc_seen)

    # The same tick with exact (static-list) points: no tracker; then with the numpy
    # reference field (the previous implementation) in a second controller, same run.
    pts_exact = body + center0

    def exact_ticks(c) -> list[float]:
        out_t = []
        for k in range(args.ticks):
            ang = 2 * np.pi * k / args.ticks
            p = np.array([np.cos(ang), np.sin(ang), 1.0])
            w0 = time.perf_counter()
            out = c.compute(k * dt, p, pts_exact, np.zeros_like(pts_exact), np.zeros(3))
            out_t.append(time.perf_counter() - w0)
            assert out.error is None, out.error
        return out_t

    from flightvf.safe_field import safe_field_reference

    ref_ctl = FieldController(mission)
    ref_ctl._field = safe_field_reference
    exact = exact_ticks(ctl)
    exact_ref = exact_ticks(ref_ctl)

    def fmt(name: str, xs: list[float]) -> None:
        a = np.array(xs) * 1e3
        print(
            f"{name:<44} median {np.median(a):7.3f} ms   p99 {np.percentile(a, 99):7.3f} ms"
            f"   max {a.max():7.3f} ms   (n={len(a)})"
        )

    print(f"commander tick, {args.points} obstacle points, {args.ticks} ticks")
    fmt("tick: state in -> setpoint out (tracker)", ticks)
    fmt("  same, CPU time of the thread", cpu)
    sa = np.array([s[:4] for s in stages])
    after_frame = np.array([s[4] for s in stages])
    fmt("  stage: state in (parse + telemetry)", sa[:, 0])
    fmt("  stage: estimate, after a frame", sa[after_frame, 1])
    fmt("  stage: estimate, no new frame", sa[~after_frame, 1])
    fmt("  stage: compute (margin + field + dF/dt)", sa[:, 2])
    fmt("  stage: setpoint out (encode + pack)", sa[:, 3])
    fmt("  tick after a frame (ticks that follow one)", np.array(ticks)[after_frame])
    fmt("  same, CPU time of the thread", np.array(cpu)[after_frame])
    print(
        f"  garbage collections during the ticks and frames: {gc_runs['all']}, "
        f"{gc_runs['in_tick']} of them inside a tick"
    )
    if cold_rows:
        ca = np.array(cold_rows)
        fmt(f"tick after 9 ms asleep (cold caches, {args.cold})", ca[:, 0])
        fmt("  same, CPU time of the thread", ca[:, 1])
        for j, name in enumerate(("state in", "estimate", "compute", "setpoint out"), 2):
            fmt(f"  stage: {name}", ca[:, j])
    fmt("field only (exact points, no tracker)", exact)
    fmt("  same, numpy reference field (previous)", exact_ref)
    print(f"  ratio previous / compiled (medians): {np.median(exact_ref) / np.median(exact):.1f}x")
    fmt(f"ingest {args.points} OBSTACLE_DISTANCE_3D, pymavlink", frames)
    fmt(f"ingest {args.points} OBSTACLE_DISTANCE_3D, fast path", fast)
    fmt(f"scan of {args.scan_points}: decode + _point_batch + tracker", scan)
    budget = 1.0 / args.rate
    share = np.median(ticks) / budget + np.median(fast) * 30.0
    print(f"CPU share of one core at {args.rate:g} Hz ticks + 30 Hz frames: {100 * share:.1f} %")
    if args.flight:
        flight(args.flight, args.rate)


def scan_path(n_points: int, body_seed: int, scans: int = 300) -> list[float]:
    """Wall s of each scan through the commander's path: one datagram of ``n_points``
    OBSTACLE_DISTANCE_3D (ids stable, the body moving) decoded at once, handed to
    ``MavlinkObstacles._point_batch`` and flushed into the tracker."""
    from bridge.framing import decode_point_datagram
    from sim.sitl.obstacle_publisher import pack_obstacle_distance_3d_batch

    rng = np.random.default_rng(body_seed)
    body = rng.normal(size=(n_points, 3)) * 0.3 + np.array([1.0, 0.0, 1.0])
    ids = np.arange(n_points, dtype=np.uint16)
    obs = MavlinkObstacles(3, [], tracker={"max_speed": 3.0}, use="points")
    obs.attach(_FastSink(), np.zeros(3))
    grams = []
    for k in range(scans + 10):
        ms = 1000 + 125 * k
        pts = body + np.array([0.0, 0.0, 0.5 * np.sin(ms / 4000)])
        pts = pts + rng.normal(size=pts.shape) * 0.005
        grams.append(pack_obstacle_distance_3d_batch(
            0, 200, 196, ms, 0, mavlink.MAV_FRAME_LOCAL_NED, ids, enu_to_ned(pts), 0.0, 50.0
        ))  # fmt: skip
    out = []
    for k, g in enumerate(grams):
        w0 = time.perf_counter()
        obs._point_batch(decode_point_datagram(g, gate=obs._want_scan), 0)
        obs.flush()
        if k >= 10:  # the tracks started
            out.append(time.perf_counter() - w0)
    assert obs.tracker.stats["accepted"] > scans * n_points // 2, obs.tracker.stats
    return out


def flight(seconds: float, rate: float) -> None:
    """A real-time SITL flight; missed ticks and achieved rate from the commander's summary."""
    import json
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root))
    from flightlab.processes import SitlProcess, free_udp_ports

    port = free_udp_ports(1)[0]
    with tempfile.TemporaryDirectory() as tmp:
        log_dir = Path(tmp) / "run"
        mission = Path(tmp) / "mission.toml"
        mission.write_text(
            'scenario = "paper-3d-dynamic"\n'
            f"duration = {seconds}\n"
            '[obstacles]\nsource = "mavlink"\n[geofence]\nmin = [-4, -4, 0.15]\nmax = [4, 4, 3]\n'
        )
        with SitlProcess(
            "paper-3d-dynamic", speed=1.0, connect=False, api_ports=[port],
            wall_timeout=seconds + 120,
        ) as _sitl:  # fmt: skip
            cmd = [sys.executable, "-m", "bridge.cli", str(mission), "--connect",
                   f"udpin:127.0.0.1:{port}", "--rate", str(rate), "--log-dir", str(log_dir),
                   "--quiet"]  # fmt: skip
            rc = subprocess.run(cmd, cwd=root, timeout=seconds + 120).returncode
        s = json.loads((log_dir / "summary.json").read_text())
    print(
        f"SITL flight at 1x, {seconds:g} s at {rate:g} Hz: exit {rc}, {s['outcome']}; "
        f"ticks {s['ticks']}, missed {s['missed_ticks']}, achieved {s['achieved_rate_hz']:.2f} Hz, "
        f"holds {s['holds']}, tick compute median {s['compute_ms_median']:.3f} ms "
        f"p99 {s['compute_ms_p99']:.3f} ms, min B {s['min_B']:.4f}, laps {s['laps']:.2f}"
    )


if __name__ == "__main__":
    main()
