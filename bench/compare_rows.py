"""Campaign rows of this tree against another commit's, cell by cell (``repr`` of floats).

    python bench/compare_rows.py --baseline a4c4e55 --runs 120 paper-family sitl-small

This tree's rows come from the local pool (2 workers), the baseline's from one process
(``git archive`` of the commit into a temporary directory, as bench_campaign.py does):
equal rows then also say that the pool, the worker's buffers and the order change
nothing. Prints the differing cells per family; exit 1 if any.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import subprocess
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from bench_campaign import ROOT, baseline_tree, load  # noqa: E402


def _rows(campaign: str, runs: int, workers: int) -> None:
    from flightlab.campaign.backends import run_local
    from flightlab.campaign.spec import load_campaign
    from flightlab.campaign.store import NONDETERMINISTIC

    spec = load_campaign(campaign)
    out = {}
    for row in run_local(spec, range(runs), workers=workers):
        out[row["index"]] = {k: repr(v) for k, v in row.items() if k not in NONDETERMINISTIC}
    print(json.dumps(out))


def rows(root: pathlib.Path, campaign: str, runs: int, workers: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(root), OPENBLAS_NUM_THREADS="1")
    code = f"import sys; sys.path.insert(0, {str(ROOT / 'bench')!r}); import compare_rows; "
    code += f"compare_rows._rows({campaign!r}, {runs}, {workers})"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=root, env=env, check=True, capture_output=True, text=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("campaigns", nargs="+")
    ap.add_argument("--baseline", required=True)
    ap.add_argument("--runs", type=int, default=120)
    args = ap.parse_args()
    tree, sha = baseline_tree(args.baseline)
    bad = 0
    try:
        for name in args.campaigns:
            now = rows(ROOT, name, args.runs, 2)
            then = rows(tree, name, args.runs, 1)
            diff = [
                (i, k, now[i][k], then[i].get(k))
                for i in sorted(now, key=int)
                for k in now[i]
                if now[i][k] != then[i].get(k)
            ]
            status = {r.get("status") for r in now.values()}
            cells = sum(len(r) for r in now.values())
            same_keys = now.keys() == then.keys()
            print(
                f"{name}: {len(now)} rows ({cells} cells, status {sorted(status)}) vs {sha} "
                f"{len(then)} rows: {len(diff)} cells differ; same indices {same_keys}; {load()}"
            )
            for d in diff[:10]:
                print("   ", d)
            bad += len(diff) + (not same_keys)
    finally:
        shutil.rmtree(tree, ignore_errors=True)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
