"""The physics stepping of a lockstep tick, in process: ``SitlRuntime._step(10,
defer_truth=True)`` (10 physics steps at 240 Hz with the PX4 endpoint's mode logic and
the ground truth after each) of a SITL runtime built as ``flightvf-sim`` builds it, its
vehicle in OFFBOARD flying the scenario's field (``flightvf.outer_loop``, the
commander's law, fed in process at 25 Hz: no wire, no second process). The obstacle
observations are taken after each tick, as the SITL's publishers take them (left to
pile up, the sensors' buffers made the stepping ~30 % slower).

    python bench/bench_tick_steps.py [--scenario paper-3d-dynamic] [--seconds 40]
                                     [--repeats 5] [--previous REV]

Prints the median microseconds of a tick's stepping (wall, and this process's CPU
time: on a shared machine the wall clock also holds the others' load) and of its truth
fold, and a
fingerprint of the flight (the truth summary, every truth row and the vehicle's final
state as exact floats). ``--previous REV``: the code of commit REV (``git archive`` into a
temporary tree) flies each repeat too, alternately with this checkout, each flight in a
fresh process with its tree on ``PYTHONPATH``; prints the paired ratios now / previous
and whether the two trees flew the same floats.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve()


def _flight(scenario: str, seconds: float) -> dict:
    import numpy as np  # noqa: PLC0415
    from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: PLC0415

    from flightlab.fly import scenario_loop_config  # noqa: PLC0415
    from flightvf.frames import enu_to_ned  # noqa: PLC0415
    from flightvf.outer_loop import OuterLoop  # noqa: PLC0415
    from sim.sitl import px4_modes as px4  # noqa: PLC0415
    from sim.sitl.cli import build_parser, build_runtime  # noqa: PLC0415
    from sim.sitl.setpoints import MASK_VELOCITY  # noqa: PLC0415
    from sim.sitl.truth import TruthRecorder  # noqa: PLC0415

    argv = [scenario, "--lockstep", "--lockstep-dt", "0.04", "--no-gcs"]
    argv += ["--api-local-ports", "0", "--api-ports", "9"]  # discard port: nothing is sent
    rt = build_runtime(build_parser().parse_args(argv))
    rt.truth = TruthRecorder(rt.world, 0.02)
    w, ep = rt.world, rt.endpoints[0]
    sc = w.scenario
    loop = OuterLoop(sc.curve, sc.params, scenario_loop_config(sc), method=sc.method)
    v = w.vehicles[0]
    n = round(0.04 / w.dt)

    def setpoint() -> None:
        st = v.estimated_state()
        pts, vel = sc.sample_obstacles(w.t)
        out = loop.step(w.t, st.pos, pts, vel, st.vel)
        u = np.zeros(3) if out.velocity is None else enu_to_ned(out.velocity)
        msg = mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, MASK_VELOCITY, 0, 0, 0, *map(float, u), 0, 0, 0, 0, 0
        )
        ep._on_setpoint(msg, w.t)

    try:
        while w.t < 1.2:  # pre-arm checks
            rt._step(n)
        assert ep.arm_request() == 0 and ep.takeoff_request(math.nan) == 0
        while ep.mode != px4.AUTO_LOITER:
            rt._step(n)
        for _ in range(30):  # the proof-of-life stream
            setpoint()
            rt._step(n)
        assert ep.set_mode_request(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6) == 0
        steps, folds, cpus = [], [], []
        t_end = w.t + seconds
        while w.t < t_end:
            setpoint()
            c0, t0 = time.process_time_ns(), time.perf_counter_ns()
            rt._step(n, defer_truth=True)
            t1, c1 = time.perf_counter_ns(), time.process_time_ns()
            rt._fold_truth()
            t2 = time.perf_counter_ns()
            for i in range(len(w.vehicles)):
                w.obstacle_observations(i)  # as the publishers take them each tick
            steps.append(t1 - t0)
            cpus.append(c1 - c0)
            folds.append(t2 - t1)
        assert ep.mode == px4.OFFBOARD and ep.armed
        summary = rt.truth.summary()
        digest = hashlib.sha256(
            json.dumps([summary, rt.truth.rows], default=repr).encode()
            + repr([x.hex() for x in (*v.true_state.pos, *v.true_state.vel)]).encode()
        ).hexdigest()[:16]
        return {
            "step_us": round(statistics.median(steps) / 1e3, 1),
            "step_cpu_us": round(statistics.median(cpus) / 1e3, 1),
            "fold_us": round(statistics.median(folds) / 1e3, 1),
            "ticks": len(steps),
            "min_body": summary["min_body_distance"],
            "min_center": summary["min_center_distance"],
            "collisions": summary["collisions"],
            "fingerprint": digest,
        }
    finally:
        rt.close()
        w.close()


def _child(tree: Path, args) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), OPENBLAS_NUM_THREADS="1")
    cmd = [sys.executable, str(HERE), "--child", "--scenario", args.scenario]
    cmd += ["--seconds", str(args.seconds)]
    out = subprocess.run(cmd, cwd=tree, env=env, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="paper-3d-dynamic")
    ap.add_argument("--seconds", type=float, default=40.0, help="OFFBOARD vehicle s a flight")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--previous", default=None, help="a commit to pair each flight with")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(_flight(args.scenario, args.seconds)), flush=True)
        return 0
    here = HERE.parents[1]
    if args.previous is None:
        for _ in range(args.repeats):
            print(json.dumps({"load": os.getloadavg()[0], **_child(here, args)}), flush=True)
        return 0
    with tempfile.TemporaryDirectory(prefix="bench-tick-steps-") as tmp:
        base = Path(tmp)
        archive = subprocess.run(
            ["git", "archive", args.previous], cwd=here, check=True, capture_output=True
        )
        subprocess.run(["tar", "-x", "-C", str(base)], input=archive.stdout, check=True)
        pairs = []
        for k in range(args.repeats):
            trees = [("previous", base), ("now", here)]
            if k % 2:
                trees.reverse()
            got = {}
            for name, tree in trees:
                got[name] = {"load": round(os.getloadavg()[0], 2), **_child(tree, args)}
                print(json.dumps({"code": name, **got[name]}), flush=True)
            pairs.append(got)
    summary: dict = {"load_end": round(os.getloadavg()[0], 2)}
    for name in ("previous", "now"):
        for key in ("step_us", "step_cpu_us", "fold_us"):
            summary[f"{name}_{key}"] = statistics.median(g[name][key] for g in pairs)
    for key in ("step_us", "step_cpu_us", "fold_us"):
        ratios = [round(g["now"][key] / g["previous"][key], 3) for g in pairs]
        summary[f"{key}_ratios"] = ratios
        summary[f"{key}_ratio_median"] = statistics.median(ratios)
    summary["same_flight"] = all(
        g["now"]["fingerprint"] == g["previous"]["fingerprint"] for g in pairs
    )
    print(json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
