"""The obstacle point stream's wire costs, per 1 000-point scan: packing in the simulator
and parsing in the commander, each against the previous implementation in the same run.

Run: ``python bench/bench_wire.py [--baseline REV]`` (a few seconds). Prints medians of
the per-scan times; the figures go into docs/results/sitl.md. ``--baseline REV`` also
times the packing of a lockstep tick's state messages (``sim.sitl.link.pack_frame``) by
the code of commit REV (its link.py, loaded from ``git show``) against this checkout's,
interleaved, with the ratio.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from bridge.framing import decode_point_datagram, split_obstacle_points  # noqa: E402
from bridge.obstacles import MavlinkObstacles  # noqa: E402
from bridge.wire import mavlink  # noqa: E402
from sim.sitl.obstacle_publisher import (  # noqa: E402
    MAX_DATAGRAM_BYTES,
    OD3D_FRAME_LEN,
    pack_obstacle_distance_3d,
    pack_obstacle_distance_3d_batch,
)

N = 1000
SCANS = 30
STEP = (MAX_DATAGRAM_BYTES // OD3D_FRAME_LEN) * OD3D_FRAME_LEN


class _Sink:
    data = b""

    def write(self, b) -> None:
        self.data = bytes(b)


def _median_ms(fn, repeats: int) -> float:
    return statistics.median(fn() for _ in range(repeats)) * 1e3


def _link_module_at(rev: str):
    """sim/sitl/link.py as of commit ``rev``, imported under another name."""
    root = Path(__file__).resolve().parents[1]
    src = subprocess.run(["git", "show", f"{rev}:sim/sitl/link.py"], cwd=root, check=True,
                         capture_output=True).stdout  # fmt: skip
    with tempfile.NamedTemporaryFile("wb", suffix=".py", delete=False) as f:
        f.write(src)
    try:
        spec = importlib.util.spec_from_file_location("_baseline_link", f.name)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = mod  # its dataclasses look their module up there
        spec.loader.exec_module(mod)
    finally:
        os.unlink(f.name)
    return mod


def tick_state_packing(rev: str) -> None:
    """The state messages of a lockstep tick packed by ``rev``'s pack_frame and by this
    checkout's, alternately (medians of 200 rounds of 200 ticks each)."""
    from sim.sitl.link import pack_frame

    old = _link_module_at(rev).pack_frame
    msgs = [
        mavlink.MAVLink_local_position_ned_message(1040, 0.1, -0.2, -1.0, 0.5, 0.4, -0.01),
        mavlink.MAVLink_attitude_quaternion_message(1040, 0.99, 0.01, -0.02, 0.1, 0.1, 0.2, 0.3),
        mavlink.MAVLink_system_time_message(1_765_000_000_000_000, 1040),
        mavlink.MAVLink_attitude_message(1040, 0.01, -0.02, 0.2, 0.1, 0.2, 0.3),
        mavlink.MAVLink_global_position_int_message(
            1040, 473977420, 85455940, 489000, 1000, 50, 40, -1, 1200
        ),
    ]
    for m in msgs:
        assert pack_frame(m, 7, 1, 1) == old(m, 7, 1, 1), m.get_type()

    def timed(fn) -> float:
        t = time.perf_counter()
        for _ in range(200):
            for m in msgs:
                fn(m, 7, 1, 1)
        return (time.perf_counter() - t) / 200

    pairs = [(timed(old), timed(pack_frame)) for _ in range(200)]
    a = statistics.median(p[0] for p in pairs) * 1e6
    b = statistics.median(p[1] for p in pairs) * 1e6
    print(f"pack a tick's 5 state messages: {rev} {a:6.2f} us, now {b:6.2f} us, ratio {b / a:.3f}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--baseline", default=None, help="also time the tick's packing of this commit")
    args = ap.parse_args()
    if args.baseline:
        tick_state_packing(args.baseline)
    rng = np.random.default_rng(0)
    ids = np.arange(N)
    xyz = rng.normal(size=(N, 3)) * 5.0
    mav = mavlink.MAVLink(_Sink(), srcSystem=200, srcComponent=196)

    def pymav() -> float:
        t = time.perf_counter()
        for pid, (x, y, z) in zip(ids.tolist(), xyz.tolist()):
            mav.send(mavlink.MAVLink_obstacle_distance_3d_message(1000, 0, 1, pid, x, y, z, 0, 100))
        return time.perf_counter() - t

    def per_frame() -> float:
        t = time.perf_counter()
        for pid, (x, y, z) in zip(ids.tolist(), xyz.tolist()):
            pack_obstacle_distance_3d(pid & 0xFF, 200, 196, 1000, 0, 1, pid, x, y, z, 0.0, 100.0)
        return time.perf_counter() - t

    def batch() -> float:
        t = time.perf_counter()
        pack_obstacle_distance_3d_batch(0, 200, 196, 1000, 0, 1, ids, xyz, 0.0, 100.0)
        return time.perf_counter() - t

    print(f"pack, pymavlink per message        {_median_ms(pymav, 5):7.3f} ms / {N} points")
    print(f"pack, struct + binascii per frame  {_median_ms(per_frame, 15):7.3f} ms")
    print(f"pack, whole scan (numpy)           {_median_ms(batch, 50):7.3f} ms")

    scans = []
    for k in range(SCANS):
        data = pack_obstacle_distance_3d_batch(
            0, 200, 196, 1000 + 100 * k, 0, 1, ids, rng.normal(size=(N, 3)), 0.0, 100.0
        )
        scans.append([data[a : a + STEP] for a in range(0, len(data), STEP)])

    def run(parse) -> float:
        obs = MavlinkObstacles(3, [], use="points")
        times = []
        for grams in scans:
            t = time.perf_counter()
            parse(obs, grams)
            times.append(time.perf_counter() - t)
            obs._pending.clear()
        return statistics.median(times)

    def frame_by_frame(obs, grams) -> None:
        for g in grams:
            points, _rest = split_obstacle_points(g, gate=obs._want_scan)
            for p in points:
                obs._point_tuple(p, 0)

    def whole_scan(obs, grams) -> None:
        obs._point_batch(decode_point_datagram(b"".join(grams), gate=obs._want_scan), 0)

    def parse_only_old(_obs, grams) -> None:
        for g in grams:
            split_obstacle_points(g)

    def parse_only_new(_obs, grams) -> None:
        decode_point_datagram(b"".join(grams))

    for label, fn in (
        ("parse, frame by frame (struct)   ", parse_only_old),
        ("parse, whole scan (numpy)        ", parse_only_new),
        ("parse + tracker input, per point ", frame_by_frame),
        ("parse + tracker input, batch     ", whole_scan),
    ):
        print(f"{label}  {min(run(fn) for _ in range(3)) * 1e3:7.3f} ms / {N} points")


if __name__ == "__main__":
    main()
