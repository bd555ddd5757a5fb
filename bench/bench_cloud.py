"""Benchmark of the anonymous-cloud tracker (flightvf.estimation.cloud).

Targets (issue 16): ``CloudTracker.update`` <= 2 ms for a 2 000-return scan and
<= 10 ms for 20 000 returns (medians). The scene: K boxes (0.5 m) moving at up to
1 m/s and turning, each seen on its near faces by a sensor at the origin, plus a
static wall; the returns are spread over the objects, with 1 cm noise and 20 %
dropouts, re-sampled every scan (anonymous: new points each time). The tracks
exist before the timing starts (the steady state of a flight).

Wall and process-CPU medians are both printed: on a shared machine the CPU time
is the steadier figure (numpy may use more than one thread, so CPU can exceed wall).
Each size is measured for the compiled tracker and for the previous implementation
(``flightvf.estimation.cloud_reference.ReferenceCloudTracker``) on the same scans in
the same run, interleaved scan by scan so that both see the same load; the ratio is
reference / compiled. The two must report the same points (checked here too).

``--baseline REV`` adds the compiled tracker of another commit to the same run (its
``flightvf/estimation``, which imports only itself, extracted with git into a
directory under the system's temp dir and imported under another package name; its
numba cache stays there): the pre-change compiled path, interleaved with the other
two, each compiled tracker right after a reference update (a second reference
instance precedes the baseline), and the ratio baseline / compiled.

``--accuracy`` reports instead what the estimates are worth on the scene's own truth
(the boxes' point-velocity RMSE and the box tracks' velocity NEES, five seeds) for the
compiled tracker and the baseline: for a change that does not keep the estimates.

Run: .venv/bin/python bench/bench_cloud.py [--baseline REV] [--accuracy]
"""

from __future__ import annotations

import argparse
import importlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from flightvf.estimation.cloud import CloudTracker, CloudTrackerConfig
from flightvf.estimation.cloud_reference import ReferenceCloudTracker

ROOT = Path(__file__).resolve().parents[1]


def baseline_trackers(rev: str):
    """(CloudTracker, CloudTrackerConfig, short sha) of the commit ``rev``."""
    git = ["git", "-C", str(ROOT)]
    sha = subprocess.check_output(git + ["rev-parse", "--short", rev], text=True).strip()
    root = Path(tempfile.gettempdir()) / f"flightvf-bench-{sha}"
    name = f"estimation_{sha}"
    pkg = root / name
    if not (pkg / "cloud.py").exists():
        pkg.mkdir(parents=True, exist_ok=True)
        files = subprocess.check_output(
            git + ["ls-tree", "--name-only", rev, "flightvf/estimation/"], text=True
        ).split()
        for f in files:
            if f.endswith(".py"):
                src = subprocess.check_output(git + ["show", f"{rev}:{f}"])
                (pkg / Path(f).name).write_bytes(src)
    sys.path.insert(0, str(root))
    mod = importlib.import_module(f"{name}.cloud")
    return mod.CloudTracker, mod.CloudTrackerConfig, sha


def boxes(t: float, k: int = 6):
    """The scene's K boxes at t: centres (K, 3), velocities (K, 3), yaw angles and yaw
    rates (K,) (each turns about its centre; the wall is static)."""
    C, Vel, psi, w = [], [], [], []
    for j in range(k):
        ang = 2 * np.pi * j / k
        v = np.array([np.cos(ang + 1), np.sin(ang + 1), 0.0])
        C.append(np.array([4 * np.cos(ang), 4 * np.sin(ang), 1.0]) + t * v)
        Vel.append(v)
        psi.append(0.3 * t * (1 if j % 2 else -1))
        w.append(0.3 * (1 if j % 2 else -1))
    return np.array(C), np.array(Vel), np.array(psi), np.array(w)


def scene(rng, n_returns: int, t: float, k: int = 6) -> np.ndarray:
    per = n_returns // (k + 1)
    out = []
    C, _, Psi, _ = boxes(t, k)
    for c, psi in zip(C, Psi):
        # points on the two faces of a 0.5 m box that face the origin (approximately)
        u = rng.uniform(-0.25, 0.25, (per, 3))
        face = rng.integers(0, 2, per)
        u[face == 0, 0] = -0.25 * np.sign(c[0])
        u[face == 1, 1] = -0.25 * np.sign(c[1])
        R = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
        out.append(c + u @ R.T)
    wall = np.column_stack([np.full(per, 7.0), rng.uniform(-5, 5, per), rng.uniform(0.2, 2.5, per)])
    P = np.concatenate(out + [wall])
    keep = rng.random(len(P)) >= 0.2
    return P[keep] + 0.01 * rng.standard_normal((int(keep.sum()), 3))


def box_velocity(P: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """The true velocity v + ω e_z × (o − c) of the box each point o of P (N, 3) is on
    (within the box's half-diagonal + 5 cm of its centre, horizontally), and which
    points are on a box: the wall's tangential motion is unobservable from re-sampled
    returns (the aperture problem), so the accuracy figures are the boxes'."""
    C, Vel, _, w = boxes(t)
    d = np.linalg.norm(P[:, None, :2] - C[None, :, :2], axis=2)
    j = np.argmin(d, axis=1)
    on = d[np.arange(len(P)), j] < 0.25 * np.sqrt(2) + 0.05
    r = P - C[j]
    v = Vel[j].copy()
    v[:, 0] -= w[j] * r[:, 1]
    v[:, 1] += w[j] * r[:, 0]
    return v, on


def accuracy(n_returns: int, frames: int, seeds, baseline=None, settle: int = 10) -> dict:
    """Point-velocity RMSE (m/s) on the boxes against the scene's truth and the velocity
    NEES of the box tracks (3 dof; the fraction inside the χ²₃ 95 % interval), per
    tracker, over ``seeds`` (the first ``settle`` scans of each not counted): what a
    change that alters the estimates must not make worse. Scans to t = (frames − 1)
    × 0.1 s; before ~4.4 s no box reaches the wall."""
    from scipy.stats import chi2  # noqa: PLC0415

    lo, hi = chi2.ppf([0.025, 0.975], 3)
    makers = {"compiled": lambda: CloudTracker(CloudTrackerConfig(dimension=3, sigma=0.01))}
    if baseline is not None:
        tracker, config, sha = baseline
        makers[f"compiled {sha}"] = lambda: tracker(config(dimension=3, sigma=0.01))
    se = {name: [] for name in makers}
    nees = {name: [] for name in makers}
    for seed in seeds:
        rng = np.random.default_rng(seed)
        trackers = {name: make() for name, make in makers.items()}
        for k in range(frames):
            t = k * 0.1
            P = scene(rng, int(n_returns / 0.8), t)
            for name, tr in trackers.items():
                tr.update(t, P)
                if k < settle:
                    continue
                e = tr.estimate(t + 0.02)
                v, on = box_velocity(e.points, t + 0.02)
                se[name].append(np.sum((e.velocities - v)[on] ** 2, axis=1))
                for track in tr.tracks:
                    vt, on_t = box_velocity(track.p[None, :], t)
                    if on_t[0]:  # (box tracks: their reference point on a box)
                        err = track.v - vt[0]
                        nees[name].append(float(err @ np.linalg.solve(track.kf.P[3:, 3:], err)))
    out = {}
    for name in makers:
        x = np.array(nees[name])
        out[name] = (
            float(np.sqrt(np.concatenate(se[name]).mean())),
            float(x.mean()),
            float(np.mean((x >= lo) & (x <= hi))),
            len(x),
        )
    return out


def bench(n_returns: int, frames: int, baseline=None) -> dict:
    """Medians (update wall ms, update CPU ms, estimate ms, points out) per tracker;
    ``baseline`` (from :func:`baseline_trackers`) adds the tracker of another commit."""
    rng = np.random.default_rng(0)
    cfg = CloudTrackerConfig(dimension=3, sigma=0.01)
    trackers = {"compiled": CloudTracker(cfg), "reference": ReferenceCloudTracker(cfg)}
    if baseline is not None:
        # each compiled tracker runs right after a reference update, as the compiled one
        # does without a baseline (the order moved the ratio by ~15 %: a tracker run
        # after the other compiled one finds caches it warmed): a second reference
        # instance, untimed, goes before the baseline
        tracker, config, sha = baseline
        trackers["reference (again)"] = ReferenceCloudTracker(cfg)
        trackers[f"compiled {sha}"] = tracker(config(dimension=3, sigma=0.01))
    dt = 0.1
    scans = [scene(rng, int(n_returns / 0.8), k * dt) for k in range(frames + 5)]
    for k in range(5):
        for tr in trackers.values():
            tr.update(k * dt, scans[k])
    times = {name: ([], [], []) for name in trackers}
    out = {}
    for k in range(5, frames + 5):
        for name, tr in trackers.items():
            wall, cpu, est = times[name]
            t0, c0 = time.perf_counter(), time.process_time()
            tr.update(k * dt, scans[k])
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            t1 = time.perf_counter()
            e = tr.estimate(k * dt + 0.02)
            est.append(time.perf_counter() - t1)
            out[name] = e
    a, b = out["compiled"], out["reference"]
    if a.ids != b.ids or not np.allclose(a.points, b.points, atol=1e-9):
        raise SystemExit("compiled and reference trackers disagree")
    res = {}
    for name, e in out.items():  # a baseline may differ on purpose: said, not fatal
        if name.startswith("compiled "):
            same = e.ids == a.ids and np.allclose(e.points, a.points, atol=1e-9)
            res["baseline_agrees"] = bool(same)
    for name, (wall, cpu, est) in times.items():
        res[name] = (
            1e3 * float(np.median(wall)),
            1e3 * float(np.median(cpu)),
            1e3 * float(np.median(est)),
            len(out[name].points),
        )
    res["n_scan"] = int(np.median([len(s) for s in scans]))
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", help="also time the compiled tracker of this commit")
    ap.add_argument(
        "--accuracy",
        action="store_true",
        help="only the accuracy on the scene's truth (velocity RMSE, NEES), seeds 0-4",
    )
    args = ap.parse_args()
    baseline = baseline_trackers(args.baseline) if args.baseline else None
    if args.accuracy:
        print("| returns per scan | tracker | box point velocity RMSE (m/s) | NEES mean (3 dof) "
              "| NEES in 95 % | NEES samples |")  # fmt: skip
        print("|---:|---|---:|---:|---:|---:|")
        for n in (2000, 20000):
            for name, (rmse, nm, n95, ns) in accuracy(n, 40, range(5), baseline).items():
                print(f"| {n} | {name} | {rmse:.4f} | {nm:.2f} | {100 * n95:.0f} % | {ns} |")
        return
    names = ["compiled", "reference"] + ([f"compiled {baseline[2]}"] if baseline else [])
    load0 = os.getloadavg()
    print(
        "| returns per scan | tracks | tracker | update median wall (ms) | update median CPU (ms) "
        "| estimate median (ms) | points out |"
    )
    print("|---:|---:|---|---:|---:|---:|---:|")
    ratios = []
    for n, frames in ((2000, 60), (20000, 30)):
        r = bench(n, frames, baseline)
        for name in names:
            u, c, e, npts = r[name]
            print(f"| {r['n_scan']} | 7 | {name} | {u:.2f} | {c:.2f} | {e:.2f} | {npts} |")
        ratios.append((r["n_scan"], r, r.get("baseline_agrees")))
    for ns, r, agrees in ratios:
        for name in names[1:]:
            rw, rc = r[name][0] / r["compiled"][0], r[name][1] / r["compiled"][1]
            print(f"{ns} returns: {name} / compiled: {rw:.2f}x (wall), {rc:.2f}x (CPU)")
        if agrees is not None:
            print(f"{ns} returns: {names[2]} reports the same points: {agrees}")
    load1 = os.getloadavg()
    print(
        f"load average (1 min) {load0[0]:.1f} at start, {load1[0]:.1f} at end; "
        f"{os.cpu_count()} cores"
    )


if __name__ == "__main__":
    main()
