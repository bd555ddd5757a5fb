"""Real-time factor of the simulator: 240 Hz physics, the inner loop of every vehicle every
step, DIRECT mode, no camera. Prints medians over repeats (targets, issue 17: 1 / 10 / 20
vehicles >= 500x / 50x / 25x), by wall clock and by this process's CPU time (the machine
may be shared: CPU time is what the simulator itself costs).

    .venv/bin/python bench/bench_sim.py [--repeats 5] [--seconds 20] [--previous DIR]

``--previous DIR``: a checkout of the previous implementation (e.g. ``git archive 48444cb |
tar -x -C DIR``); every repeat of a case is then run once on each tree, back to back (the
order alternating), each in a fresh subprocess with ``PYTHONPATH`` on its tree, so both
see the same load; the ratio is the median of these paired ratios, current / previous.
Without it, the Python reference path of this tree (``World(compiled=False)``) is the
comparison, paired the same way in this process.
Each case also fingerprints its last flight (every vehicle's final state and the safety
record: minimum distances, contacts, events, last obstacle distances, as exact floats);
the ``same flight`` column says whether the two implementations flew the same floats.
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
import time

import pybullet as p

from sim.sensors import LidarConfig
from sim.world import World

LIDAR = LidarConfig(n_azimuth=360, n_elevation=3, elevation_deg=(-15.0, 15.0), range=10.0)


def _fly(world: World, seconds: float) -> tuple[float, float]:
    """Wall and CPU seconds to simulate ``seconds`` with changing velocity setpoints (1 Hz)."""
    vs = world.vehicles
    t0 = time.perf_counter()
    c0 = time.process_time()
    for k in range(round(seconds)):
        a = 0.7 * k
        for i, v in enumerate(vs):
            v.set_velocity_setpoint(
                [0.5 * math.cos(a + i), 0.5 * math.sin(a + i), 0.0], yaw_rate=0.2
            )
        world.run(1.0)
    return time.perf_counter() - t0, time.process_time() - c0


def fingerprint(world: World) -> str:
    """A digest of the vehicles' exact final states and the safety record."""
    parts = []
    for v in world.vehicles:
        s = v.true_state
        parts += [x.hex() for x in (*s.pos, *s.vel, *s.quat_xyzw, *v.rpm)]
    s = world.safety
    # Vehicle-pair entries of ``last`` are left out: a pair skipped in a step (no contact,
    # no new minimum possible) keeps its previous figure unless read in that step
    # (sim.safety.PairDistances; tests/test_sim_fleet.py checks the read-in-step figures).
    # Obstacle entries are read with get, which measures a deferred pair now.
    obstacle_last = sorted(
        (k, s.last.get(k)) for k in list(s.last) if not k[1].startswith("vehicle:")
    )
    parts.append(repr((s.summary(), s.events, obstacle_last)))
    return hashlib.sha256(" ".join(parts).encode()).hexdigest()[:16]


def rtf(
    n: int,
    seconds: float,
    repeats: int,
    scenario=None,
    airframe: str = "cf2x",
    seed0: int = 0,
    **kw,
) -> tuple[float, float, str]:
    """Median real-time factors (wall clock, CPU time of this process) and the last
    flight's fingerprint."""
    wall, cpu = [], []
    for r in range(seed0, seed0 + repeats):
        w = World(
            scenario, n_vehicles=n, airborne=True, spacing=1.0, airframe=airframe, seed=r, **kw
        )
        dw, dc = _fly(w, seconds)
        wall.append(seconds / dw)
        cpu.append(seconds / dc)
        digest = fingerprint(w)
        w.close()
    return statistics.median(wall), statistics.median(cpu), digest


def bare_bullet(seconds: float, repeats: int) -> tuple[float, float]:
    out, cpu = [], []
    for _ in range(repeats):
        c = p.connect(p.DIRECT)
        p.setTimeStep(1 / 240, physicsClientId=c)
        p.createMultiBody(
            0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c), physicsClientId=c
        )
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=0.06, height=0.025, physicsClientId=c)
        p.createMultiBody(0.027, col, basePosition=[0, 0, 1], physicsClientId=c)
        n = round(seconds * 240)
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(n):
            p.stepSimulation(physicsClientId=c)
        out.append(seconds / (time.perf_counter() - t0))
        cpu.append(seconds / (time.process_time() - c0))
        p.disconnect(c)
    return statistics.median(out), statistics.median(cpu), ""


def bullet_floor(n: int, seconds: float, repeats: int) -> tuple[float, float, str]:
    """The PyBullet calls a step of n vehicles cannot do without, and nothing else: per
    body the two state reads and the force and torque (the weight, so it hovers), then
    the step. What is left of a vehicle step's cost is the controller and the glue."""
    out, cpu = [], []
    for r in range(repeats):
        w = World(None, n_vehicles=n, airborne=True, spacing=1.0, seed=r)
        c = w.client
        gp, gv = p.getBasePositionAndOrientation, p.getBaseVelocity
        force, torque, frame = p.applyExternalForce, p.applyExternalTorque, p.WORLD_FRAME
        lift = (0.0, 0.0, w.airframe.weight)
        bodies = [v.body for v in w.vehicles]
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(round(seconds * 240)):
            for b in bodies:
                pos, _ = gp(b, c)
                gv(b, c)
                force(b, -1, lift, pos, frame, c)
                torque(b, -1, (0.0, 0.0, 0.0), frame, c)
            p.stepSimulation(c)
        out.append(seconds / (time.perf_counter() - t0))
        cpu.append(seconds / (time.process_time() - c0))
        w.close()
    return statistics.median(out), statistics.median(cpu), ""


CASES = [
    ("bare Bullet step, 1 body, no controller", "bare", {}, None),
    ("cf2x, 1 vehicle, no obstacles", 1, {}, 500.0),
    ("cf2x, 10 vehicles, no obstacles", 10, {}, 50.0),
    ("cf2x, 20 vehicles, no obstacles", 20, {}, 25.0),
    ("generic_quad, 1 vehicle", 1, {"airframe": "generic_quad"}, None),
    (
        "cf2x, 1 vehicle, paper-2d-dynamic (moving obstacle, safety, sensing)",
        1,
        {"scenario": "paper-2d-dynamic"},
        None,
    ),
    (
        "cf2x, 1 vehicle, crossing-fast + lidar 360 x 3 rays at 10 Hz",
        1,
        {"scenario": "crossing-fast", "lidar": True},
        None,
    ),
    ("cf2x, 10 vehicles, paper-2d-dynamic", 10, {"scenario": "paper-2d-dynamic"}, None),
    ("floor: the PyBullet calls of 1 vehicle alone", "floor", {"n": 1}, None),
    ("floor: the PyBullet calls of 10 vehicles alone", "floor", {"n": 10}, None),
    ("floor: the PyBullet calls of 20 vehicles alone", "floor", {"n": 20}, None),
]


def run_case(
    k: int, seconds: float, repeats: int, reference: bool = False, seed0: int = 0
) -> tuple:
    _, n, kw, _ = CASES[k]
    if n == "bare":
        return bare_bullet(seconds, repeats)
    if n == "floor":
        return bullet_floor(kw["n"], seconds, repeats)
    kw = dict(kw)
    if kw.pop("lidar", False):
        kw["lidar"] = LIDAR
    if reference:
        kw["compiled"] = False
    return rtf(n, seconds, repeats, seed0=seed0, **kw)


def run_tree(directory: str, k: int, seconds: float, seed: int) -> tuple:
    """One repeat (seed) of case k on the tree in ``directory``, in a fresh subprocess."""
    env = dict(os.environ, PYTHONPATH=os.path.abspath(directory))
    out = subprocess.run(
        [sys.executable, os.path.abspath(__file__), "--_case", json.dumps([k, seconds, seed])],
        env=env,
        cwd=directory,
        check=True,
        capture_output=True,
        text=True,
    )
    return tuple(json.loads(out.stdout.strip().splitlines()[-1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--previous", help="checkout of the previous implementation")
    ap.add_argument("--only", help="comma-separated case numbers (0-based)")
    ap.add_argument("--_case", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a._case:
        k, seconds, seed = json.loads(a._case)
        print(json.dumps(run_case(k, seconds, 1, seed0=seed)))
        return
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    ks = range(len(CASES)) if not a.only else [int(x) for x in a.only.split(",")]
    what = f"previous ({a.previous})" if a.previous else "Python reference (compiled=False)"
    rows = []
    for k in ks:
        if CASES[k][1] in ("bare", "floor"):
            now = run_case(k, a.seconds, a.repeats)
            rows.append((CASES[k][0], now, now, (1.0, 1.0), CASES[k][3]))
            continue
        if a.previous:
            pairs = []
            for r in range(a.repeats):
                trees = [here, a.previous] if r % 2 == 0 else [a.previous, here]
                got = {d: run_tree(d, k, a.seconds, r) for d in trees}
                pairs.append((got[here], got[a.previous]))
        else:
            pairs = [
                (run_case(k, a.seconds, 1, seed0=r), run_case(k, a.seconds, 1, True, r))
                for r in range(a.repeats)
            ]
        med = statistics.median
        now = (med(x[0] for x, _ in pairs), med(x[1] for x, _ in pairs))
        before = (med(y[0] for _, y in pairs), med(y[1] for _, y in pairs))
        ratio = (med(x[0] / y[0] for x, y in pairs), med(x[1] / y[1] for x, y in pairs))
        same = all(x[2] == y[2] for x, y in pairs)
        rows.append((CASES[k][0], (*now, same), (*before, same), ratio, CASES[k][3]))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"median real-time factor, {a.repeats} repeats of {a.seconds:g} s simulated, 240 Hz, "
        f"{os.cpu_count()} CPUs, load average {load:.1f} at the end; before = {what}"
    )
    print(
        "| case | wall RTF | CPU RTF | before: wall / CPU | paired ratio (wall, CPU) | target "
        "| same flight |"
    )
    print("|---|---:|---:|---:|---:|---:|---|")
    for name, (x, y, same), (bx, by, _), (rx, ry), target in rows:
        tgt = f">= {target:g}x" if target else ""
        flag = "" if same == "" else ("yes" if same else "NO")
        print(
            f"| {name} | {x:.1f}x | {y:.1f}x | {bx:.1f}x / {by:.1f}x | "
            f"{rx:.2f} / {ry:.2f} | {tgt} | {flag} |"
        )


if __name__ == "__main__":
    main()
