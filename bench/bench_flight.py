"""Quadrotor flights of the paper's scenarios, safe field vs baseline, judged by the
simulator's ground truth: the SITL half of the table in docs/results/flight.md.

    python bench/bench_flight.py [--duration-2d-static 30] [--duration 60] [--out runs/bench-flight]

Each row is one flight: the simulator and the commander as two processes over loopback
MAVLink, lockstep at 25 Hz (flightlab/flights.py, the tests' harness too), the same
missions as tests/test_flight_scenarios.py but longer. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from flightlab.flights import SCENARIO_MISSION as MISSION  # noqa: E402
from flightlab.flights import flight_figures as figures  # noqa: E402
from flightlab.flights import fly  # noqa: E402


def _response(scenario: str) -> str:
    """The flown cf2x's identified response (sim/airframes/cf2x.toml), as a mission table."""
    from sim.airframes import load_airframe

    r = load_airframe("cf2x").vehicle_response(3 if scenario.startswith("paper-3d") else 2)
    return (
        f"\n[response]\nlag = {r.lag}\naccel = {r.accel}\nspeed_max = {r.speed_max}\n"
        f"radius = {r.radius}\n"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0, help="follow s (dynamic scenarios)")
    ap.add_argument("--duration-2d-static", type=float, default=30.0)
    ap.add_argument("--out", default="runs/bench-flight")
    ap.add_argument("--scenarios", default="paper-2d-static,paper-2d-dynamic,paper-3d-dynamic")
    ap.add_argument("--methods", default="safe,baseline")
    ap.add_argument("--margins", default="approach,none", help="vehicle margin modes to fly")
    args = ap.parse_args(argv)
    out = Path(args.out)
    rows = []
    for sc in args.scenarios.split(","):
        dur = args.duration_2d_static if sc == "paper-2d-static" else args.duration
        for method in args.methods.split(","):
            for margin in args.margins.split(","):
                w0 = time.monotonic()
                body = MISSION.format(scenario=sc, duration=dur, method=method)
                body = f'margin = "{margin}"\n' + body + _response(sc)
                name = f"{sc}-{method}-{margin}"
                res = fly(out, sc, body, lockstep=True, timeout=4 * dur + 120, name=name)
                f = figures(res)
                f["wall"] = time.monotonic() - w0
                f["rc"] = res.rc
                rows.append((sc, f"{method}, margin {margin}", dur, f))
                print(sc, method, margin, f, flush=True)
    print()
    print("| scenario | method | follow [s] | min true distance, centre / body [m] | collisions"
          " following (landing) | path error last 10 s [m] | max ‖dF/dt‖ [m/s²] |"
          " setpoint rate [Hz] | wall [s] |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    for sc, method, _dur, f in rows:
        print(
            f"| {sc} | {method} | {f['follow_s']:.0f} | {f['min_center']:.3f} / "
            f"{f['min_body']:.3f} | {f['collisions']} ({f['landing_collisions']}) | "
            f"{f['path_last10s']:.3f} | {f['max_dFdt']:.1f} | {f['rate_hz']:.1f} | "
            f"{f['wall']:.0f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
