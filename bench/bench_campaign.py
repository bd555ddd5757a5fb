"""Campaign throughput and the large kinematic campaign of the paper's parameter family.

    python bench/bench_campaign.py                 # runs/s: local pool vs one process
    python bench/bench_campaign.py --big 10000     # + the 10 000-run campaign (resumable)

Prints medians; the machine is shared, so the load average is printed with
every figure. The big campaign is stored in runs/bench-paper-family and resumes
if interrupted (run the same command again).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from flightlab.campaign.backends import run_local, run_serial
from flightlab.campaign.spec import load_campaign


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.2f}/{five:.2f} (1/5 min) on {os.cpu_count()} cores"


def throughput(spec, n: int, workers: int) -> tuple[float, float]:
    t0 = time.perf_counter()
    rows = list(run_local(spec, range(n), workers=workers))
    wall = time.perf_counter() - t0
    per_run = statistics.median(r["wall_time"] for r in rows)
    return n / wall, per_run


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--campaign", default="paper-family")
    ap.add_argument("--runs", type=int, default=60, help="runs per throughput trial")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--big", type=int, default=0, help="size of the large campaign (0: skip)")
    ap.add_argument("--out", default="runs/bench-paper-family")
    args = ap.parse_args()
    spec = load_campaign(args.campaign)
    workers = os.cpu_count() or 1
    print(f"campaign {spec.name} ({spec.mode}, duration {spec.duration.values}, dt {spec.dt})")
    list(run_serial(spec, range(2)))  # warm imports
    for w in sorted({1, workers}):
        rates, per = [], []
        for _ in range(args.repeats):
            r, p = throughput(spec, args.runs, w)
            rates.append(r)
            per.append(p)
        print(
            f"workers {w}: median {statistics.median(rates):.2f} runs/s "
            f"(trials {', '.join(f'{x:.2f}' for x in rates)}), median run "
            f"{statistics.median(per) * 1e3:.0f} ms wall; {load()}"
        )
    if args.big:
        from flightlab.campaign.cli import _print_summary, run_campaign

        big = spec.with_overrides(runs=args.big)
        print(f"big campaign: {args.big} runs into {args.out}; {load()}")
        s = run_campaign(big, args.out, progress=True)
        _print_summary(s)
        print(f"elapsed {s['elapsed']:.0f} s for {s['new_runs']} new runs; {load()}")


if __name__ == "__main__":
    main()
