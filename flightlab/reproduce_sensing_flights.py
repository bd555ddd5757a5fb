"""Issue 16's closed-loop comparison flown by the quadrotor over MAVLink.

The real simulator and the real commander as processes on loopback, lockstep, the cf2x
with the commander's vehicle margin, judged by the simulator's ground truth. The same
scenarios as the kinematic table (``flightlab.reproduce_sensing``) and the same sensor
settings, each flown with what the commander is told about the obstacles:

- ``points-ids``: every surface sample with its stable id (OBSTACLE_DISTANCE_3D with
  ``obstacle_id``), the point tracker;
- ``lidar``: the simulator's 3-D lidar (360 × 16 beams over ±30°, 10 Hz, 8 m, σ 1 cm,
  20 % of the returns lost), anonymous returns (``obstacle_id`` = UINT16_MAX), the
  commander's ``CloudTracker``;
- ``depth-ring`` / ``depth``: four depth cameras (or one forward), 64 × 48, 73° × 58°,
  15 Hz, 5 m, σ 5 mm + 0.002 z², 20 % of the pixels lost;
- ``depth-heading``: the one forward camera with the mission's ``yaw = "velocity"``
  (the vehicle turns the camera where it flies);
- ``no-ff``: ``points-ids`` with ``[obstacles] feedforward = false`` (ȯ = 0: no
  ∂D^h/∂t feed-forward; the paper's ablation).

    python -m flightlab.reproduce_sensing_flights --out runs/sensing-flights \
        [--scenarios ...] [--sources ...] [--duration 20] [--json rows.json]

Prints one JSON row per flight and a markdown table (docs/results/sensing.md).
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from pathlib import Path

from flightlab.flights import flight_figures, fly
from flightlab.reproduce_sensing import SCENARIOS, two_crossing_data

SOURCES = ("points-ids", "lidar", "depth-ring", "depth", "depth-heading", "no-ff")

LIDAR = (
    "n_azimuth=360,n_elevation=16,elevation_deg=-30.0:30.0,range=8.0,rate=10.0,std=0.01,dropout=0.2"
)
DEPTH = (
    "width=64,height=48,far=5.0,rate=15.0,std=0.005,std_quadratic=0.002,dropout=0.2,"
    "mount=0.0:0.0:0.0"
)
RING = ",yaw_offsets_deg=0.0:90.0:180.0:270.0"  # one forward camera is the default


def coverage_key(yaws_deg: Sequence[float]) -> str:
    """``[obstacles] coverage`` of the depth cameras at these yaws, each its horizontal
    field of view (72.9°), for the commander's envelope check."""
    from sim.depth_camera import DepthCameraConfig

    hfov = DepthCameraConfig().hfov_deg
    arcs = ", ".join(f"[{y - hfov / 2:.2f}, {y + hfov / 2:.2f}]" for y in yaws_deg)
    return f"coverage = [{arcs}]"


MISSION = """
scenario = "{scenario}"
takeoff_altitude = 1.0
duration = {duration}
accel_feedforward = true
yaw = "{yaw}"
[obstacles]
source = "{source}"
{obstacle_keys}
[response]                 # the cf2x flown, as sim/airframes/cf2x.toml identifies it
lag = 0.204
accel = {accel}
speed_max = 3.0
radius = 0.06
"""

# The anonymous tracker's settings of the kinematic experiment and the lidar flight test.
CLOUD_TRACKER = "[obstacles.tracker]\nsigma = 0.03\nq = 0.5\nq_yaw = 0.1\nmin_points = 4"


def flight_setup(source: str) -> tuple[str, str, list[str]]:
    """(mission obstacle source, extra [obstacles] keys, simulator arguments)."""
    if source in ("points-ids", "no-ff"):
        keys = 'use = "points"' + ("\nfeedforward = false" if source == "no-ff" else "")
        return "mavlink", keys, []
    anonymous = ["--no-points", "--no-poses"]
    if source == "lidar":
        return "lidar", 'coverage = "all"\n' + CLOUD_TRACKER, ["--lidar", LIDAR, *anonymous]
    if source in ("depth", "depth-ring", "depth-heading"):
        ring = source == "depth-ring"
        camera = DEPTH + (RING if ring else "")
        keys = coverage_key((0.0, 90.0, 180.0, 270.0) if ring else (0.0,))
        return "depth", keys + "\n" + CLOUD_TRACKER, ["--depth-camera", camera, *anonymous]
    raise ValueError(f"source must be one of {', '.join(SOURCES)}, got {source!r}")


def scenario_path(name: str, out: Path) -> str:
    """A builtin name, or the file of a scenario only this experiment defines."""
    if name != "two-crossing":
        return name
    from flightlab.campaign.tomlio import dumps

    path = out / "two-crossing.toml"
    path.write_text(dumps(two_crossing_data()))
    return str(path)


def mission_for(scenario: str, source: str, duration: float) -> tuple[str, list[str]]:
    """(mission text, simulator arguments) of one flight: ``scenario`` a builtin name or a
    scenario file's path, ``source`` one of :data:`SOURCES`."""
    kind, keys, sim_args = flight_setup(source)
    accel = 2.9 if "paper-3d-dynamic" in scenario else 3.55  # the cf2x's worse axis in 3-D
    yaw = "velocity" if source == "depth-heading" else "fixed"
    mission = MISSION.format(
        scenario=scenario, duration=duration, source=kind, obstacle_keys=keys, accel=accel,
        yaw=yaw,
    )  # fmt: skip
    return mission, sim_args


def fly_one(name: str, source: str, out: Path, duration: float) -> dict:
    """Fly one scenario with one obstacle source; the ground-truth row."""
    scenario = scenario_path(name, out)
    mission, sim_args = mission_for(scenario, source, duration)
    res = fly(
        out, scenario, mission, lockstep=True, sim_args=sim_args, name=f"{name}-{source}",
        timeout=max(120.0, 6.0 * duration),
    )  # fmt: skip
    row: dict = {"scenario": name, "source": source, "rc": res.rc}
    if not res.ticks or not res.truth:
        row["error"] = "no ticks or no ground truth: " + res.text[-400:]
        return row
    f = flight_figures(res)
    obs = res.summary.get("obstacles", {})
    row.update(
        follow_s=round(f["follow_s"], 2),
        collisions=f["collisions"],
        min_center=round(f["min_center"], 4),
        min_body=round(f["min_body"], 4),
        radius=f["radius"],
        path_last10s=round(f["path_last10s"], 3),
        rate_hz=f["rate_hz"],
        holds=res.summary.get("holds"),
        scans=obs.get("scans"),
        tracks_created=obs.get("created"),
        inside_envelope=res.summary.get("envelope", {}).get("inside"),
    )
    return row


def markdown(rows: list[dict]) -> str:
    head = (
        "| scenario | obstacles known by | follow [s] | min distance centre / body [m] "
        "| collisions | path error last 10 s [m] | scans tracked |\n"
        "|---|---|---:|---|---:|---:|---:|\n"
    )
    lines = []
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['scenario']} | {r['source']} | — | {r['error'][:60]} | | | |")
            continue
        scans = "—" if r.get("scans") is None else r["scans"]
        lines.append(
            f"| {r['scenario']} | {r['source']} | {r['follow_s']:.1f} | "
            f"{r['min_center']:.3f} / {r['min_body']:.3f} | {r['collisions']} | "
            f"{r['path_last10s']:.3f} | {scans} |"
        )
    return head + "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="runs/sensing-flights")
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    ap.add_argument("--sources", nargs="+", default=list(SOURCES), choices=SOURCES)
    ap.add_argument("--duration", type=float, default=20.0, help="s of following")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if not (math.isfinite(a.duration) and a.duration > 0):
        ap.error(f"--duration must be > 0, got {a.duration}")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in a.scenarios:
        for source in a.sources:
            try:
                row = fly_one(name, source, out, a.duration)
            except Exception as exc:  # one flight that cannot start must not end the table
                row = {"scenario": name, "source": source, "error": f"{type(exc).__name__}: {exc}"}
            rows.append(row)
            print(json.dumps(row), flush=True)
    print(markdown(rows))
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
