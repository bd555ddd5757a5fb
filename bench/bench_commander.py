"""Per-tick compute of the commander: state in -> setpoint out, with 1 000 obstacle points.

One tick, as ``bridge.controller.Commander.tick`` does it, without the network:

  1. parse a LOCAL_POSITION_NED datagram and run the telemetry handler (NED -> world);
  2. obstacle estimate at t from the tracker (1 000 point tracks), or exact sampling;
  3. F(p, t) (flightvf.safe_field with all terms) -> bounded velocity;
  4. encode + pack SET_POSITION_TARGET_LOCAL_NED.

Also timed apart: ingesting one frame of 1 000 OBSTACLE_DISTANCE_3D messages
(parse, dispatch, one batched tracker update) -- that work happens once per
observation frame, not per tick.

    .venv/bin/python bench/bench_commander.py [--ticks 2000] [--points 1000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from bridge.connection import mavlink
from bridge.controller import FieldController
from bridge.mission import loads_mission
from bridge.obstacles import MavlinkObstacles
from bridge.offboard import Setpoint, encode_setpoint
from flightvf.frames import enu_to_ned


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
    args = ap.parse_args()

    mission = loads_mission(
        'scenario = "paper-3d-dynamic"\n[obstacles]\nsource = "mavlink"\n', "bench.toml"
    )
    ctl = FieldController(mission)
    sink = _Sink()
    obs = MavlinkObstacles(3, [], tracker={"sigma": 0.01, "q": 1.0})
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

    # Warm the tracks up (a few frames), then alternate ticks and frames at 30 Hz of data.
    t = 0.0
    for _ in range(5):
        frame(t)
        t += 1.0 / 30.0
    ticks, frames = [], []
    next_frame = t
    p = np.array([-1.0, 0.3, 1.0])
    for k in range(args.ticks):
        if t >= next_frame:
            frames.append(frame(t))
            next_frame += 1.0 / 30.0
        # The vehicle approaches the obstacle and goes round it (positions along a circle).
        ang = 2 * np.pi * k / args.ticks
        p = np.array([np.cos(ang), np.sin(ang), 1.0])
        pn = enu_to_ned(p)
        buf = enc_v.local_position_ned_encode(int(t * 1e3), *pn, 0.0, 0.0, 0.0).pack(enc_v)

        w0 = time.perf_counter()
        sink.dispatch(rx.parse_char(buf))
        st = tel.state
        pts, vel, _age = obs.estimate(t)
        out = ctl.compute(t, st.pos, pts, vel)
        v = out.velocity if out.velocity is not None else np.zeros(3)
        encode_setpoint(sink, 1, 1, int(t * 1e3), Setpoint(v, 0.0)).pack(sink.mav)
        ticks.append(time.perf_counter() - w0)
        assert len(pts) == args.points
        t += dt

    # The same tick with exact (static-list) points: no tracker.
    exact = []
    pts_exact = body + center0
    for k in range(args.ticks):
        ang = 2 * np.pi * k / args.ticks
        p = np.array([np.cos(ang), np.sin(ang), 1.0])
        w0 = time.perf_counter()
        out = ctl.compute(k * dt, p, pts_exact, np.zeros_like(pts_exact))
        exact.append(time.perf_counter() - w0)

    def fmt(name: str, xs: list[float]) -> None:
        a = np.array(xs) * 1e3
        print(
            f"{name:<44} median {np.median(a):7.3f} ms   p99 {np.percentile(a, 99):7.3f} ms"
            f"   max {a.max():7.3f} ms   (n={len(a)})"
        )

    print(f"commander tick, {args.points} obstacle points, {args.ticks} ticks")
    fmt("tick: state in -> setpoint out (tracker)", ticks)
    fmt("field only (exact points, no tracker)", exact)
    fmt(f"ingest one frame of {args.points} OBSTACLE_DISTANCE_3D", frames)
    budget = 1.0 / args.rate
    share = np.median(ticks) / budget + np.median(frames) * 30.0
    print(f"CPU share of one core at {args.rate:g} Hz ticks + 30 Hz frames: {100 * share:.1f} %")


if __name__ == "__main__":
    main()
