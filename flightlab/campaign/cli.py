"""``campaign``: run, resume, report and replay randomised safety campaigns.

    campaign run paper-family --out runs/paper --runs 10000       # local pool, all cores
    campaign run paper-family --ray-address auto                  # on a Ray cluster
    campaign report runs/paper                                    # report.md, margins.png
    campaign replay runs/paper/campaign.toml --index 42           # one run alone
    campaign export runs/paper/campaign.toml --index 42 -o run42.toml   # as a scenario file
    campaign validate my-family.toml ; campaign examples

Running the same ``run`` command again resumes: runs already in
``results.csv`` are not run again.

Exit codes: 0 done; 1 every new run of ``run`` failed with an error (or ``replay``
differs from the stored row); 2 bad input (campaign file, option, directory), one
line on stderr naming the file and field or the option; 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import signal
import sys
import time

from flightlab.campaign.spec import (
    EXAMPLES,
    MAX_RUNS,
    CampaignError,
    CampaignSpec,
    load_campaign,
)
from flightvf.tomlfile import TomlError

MAX_SHOWN_ERRORS = 5  # run errors printed as they happen (all are in results.csv)


class UsageError(ValueError):
    """A bad option or path: one line on stderr, exit 2."""


def preload_summary(report: bool) -> None:
    """Import what the summary and the report need after the runs (pandas, scipy.special,
    matplotlib's Agg pyplot: ~1 s of one core).

    Called at the first row: the pool's parent is one of its workers, and while it
    imports these the other workers keep taking runs from the shared counter, so the
    imports overlap the runs instead of following the last one with a core idle. In
    one process it is the same work, earlier.
    """
    import pandas  # noqa: F401
    import scipy.special  # noqa: F401

    if report:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot  # noqa: F401


def run_campaign(
    spec: CampaignSpec,
    out: str | pathlib.Path,
    *,
    backend: str = "local",
    workers: int | None = None,
    ray_address: str | None = None,
    progress: bool = True,
    parquet: bool = False,
    overwrite: bool = False,
    report: bool = True,
    allow_code_change: bool = False,
) -> dict:
    """Run (or resume) ``spec`` into directory ``out``; returns the report summary."""
    from flightlab.campaign.backends import run_backend
    from flightlab.campaign.report import summarize, write_report
    from flightlab.campaign.store import ResultStore

    store = ResultStore(out, spec, overwrite=overwrite, allow_code_change=allow_code_change)
    pending = store.pending(spec.runs)
    bar = None
    if progress:
        from tqdm import tqdm

        # tqdm's monitor thread would make this process multi-threaded, and the local
        # pool then cannot fork it (it falls back to the slower fork server).
        tqdm.monitor_interval = 0
        bar = tqdm(
            total=spec.runs,
            initial=spec.runs - len(pending),
            unit="run",
            desc=spec.name,
            dynamic_ncols=True,
        )
    violations = errors = stored = 0
    say = bar.write if bar is not None else (lambda text: print(text, file=sys.stderr))
    t0 = time.perf_counter()
    try:
        with store:
            for rec in run_backend(
                spec, pending, backend=backend, workers=workers, ray_address=ray_address
            ):
                store.append([rec])
                if stored == 0:
                    preload_summary(report)
                stored += 1
                violations += bool(rec.get("lambda_violation"))
                if rec["status"] == "error":
                    if errors < MAX_SHOWN_ERRORS:
                        say(f"{spec.source}: run {rec['index']}: {rec.get('error')}")
                    errors += 1
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(violations=violations, errors=errors, refresh=False)
    finally:
        if bar is not None:
            bar.close()
    elapsed = time.perf_counter() - t0
    if parquet:
        store.write_parquet()
    summary = summarize(store.frame())
    summary["new_runs"] = len(pending)
    summary["new_errors"] = errors
    summary["elapsed"] = elapsed
    if report:
        summary["report"] = str(write_report(out, spec))
    return summary


def _default_out(spec: CampaignSpec) -> pathlib.Path:
    return pathlib.Path("runs") / f"campaign-{spec.name}-seed{spec.seed}"


def _print_summary(s: dict) -> None:
    print(
        f"{s['runs']} runs stored ({s['completed']} completed, {s['errors']} errors, "
        f"{s['invalid']} invalid); {s.get('new_runs', 0)} new in {s.get('elapsed', 0):.1f} s"
    )
    for g in s["groups"]:
        ub = g["upper95"]
        print(
            f"  {g['group']:<22} runs {g['runs']:>6}  λ violations {g['lambda_violations']:>5}  "
            f"collisions {g['collisions']:>5}  95% upper bound "
            f"{'–' if math.isnan(ub) else f'{ub:.3g}'}"
        )
    if "report" in s:
        print(f"report: {s['report']}")


def _check_int(option: str, value: int | None, lo: int, hi: int | None = None) -> None:
    if value is None:
        return
    if value < lo or (hi is not None and value > hi):
        rule = f"must be >= {lo}" if hi is None else f"must be in [{lo}, {hi}]"
        raise UsageError(f"{option}: {rule}, got {value}")


def _load(path: str, seed: int | None = None, runs: int | None = None) -> CampaignSpec:
    _check_int("--seed", seed, 0)
    _check_int("--runs", runs, 1, MAX_RUNS)
    spec = load_campaign(path)
    if seed is not None or runs is not None:
        spec = spec.with_overrides(seed=seed, runs=runs)
    return spec


def _check_index(spec: CampaignSpec, index: int) -> None:
    if not 0 <= index < spec.runs:
        raise UsageError(
            f"--index: must be a run of {spec.source}, 0 <= index < {spec.runs}, got {index}"
        )


def cmd_run(args) -> int:
    from flightlab.campaign.backends import check_ray_address, check_workers

    check_workers(args.workers)
    spec = _load(args.campaign, args.seed, args.runs)
    check_ray_address(args.ray_address)  # fail fast, before a results directory exists
    out = pathlib.Path(args.out) if args.out else _default_out(spec)
    backend = "ray" if args.ray_address else ("serial" if args.workers == 1 else "local")
    s = run_campaign(
        spec,
        out,
        backend=backend,
        workers=args.workers,
        ray_address=args.ray_address,
        progress=not args.no_progress,
        parquet=args.parquet,
        overwrite=args.overwrite,
        allow_code_change=args.allow_code_change,
    )
    _print_summary(s)
    if s["new_runs"] > 0 and s["new_errors"] == s["new_runs"]:
        print(
            f"campaign: {spec.source}: every one of the {s['new_runs']} new runs failed "
            "with an error (see the error column of results.csv)",
            file=sys.stderr,
        )
        return 1
    return 0


def cmd_report(args) -> int:
    from flightlab.campaign.report import summarize, write_report
    from flightlab.campaign.store import load_results

    _check_int("--worst", args.worst, 0)
    d = pathlib.Path(args.directory)
    if not d.is_dir():
        why = "no such directory" if not d.exists() else "not a directory"
        raise UsageError(f"{d}: {why} (a campaign results directory)")
    if not (d / "campaign.toml").is_file():
        raise UsageError(f"{d}: no campaign.toml here (not a campaign results directory)")
    if not (d / "results.csv").is_file() and not (d / "results.parquet").is_file():
        raise UsageError(f"{d}: no results.csv or results.parquet (no run stored yet)")
    path = write_report(args.directory, worst=args.worst)
    s = summarize(load_results(args.directory))
    s["report"] = str(path)
    _print_summary(s)
    return 0


def cmd_replay(args) -> int:
    from flightlab.campaign.execute import execute_run
    from flightlab.campaign.store import NONDETERMINISTIC, load_results

    spec = _load(args.campaign, args.seed)
    _check_index(spec, args.index)
    rec = execute_run(spec, args.index)
    print(json.dumps(rec, indent=1, default=str))
    results = pathlib.Path(args.campaign).parent / "results.csv"
    meta = results.parent / "meta.json"
    if results.exists() and meta.exists() and args.seed is None:
        from flightlab.campaign.store import code_fingerprint

        stored_code = json.loads(meta.read_text()).get("code")
        if stored_code != code_fingerprint(spec.mode):
            print(
                f"note: the stored rows were computed by other code (source hash {stored_code}, "
                f"now {code_fingerprint(spec.mode)}); differences are expected"
            )
    if results.exists() and args.seed is None:
        df = load_results(results.parent)
        row = df[df["index"] == args.index]
        if len(row):
            stored = row.iloc[0].to_dict()
            diff = [
                k
                for k, v in rec.items()
                if k not in NONDETERMINISTIC and k in stored and not _same(v, stored[k])
            ]
            print("matches the stored result" if not diff else f"DIFFERS from stored: {diff}")
            return 0 if not diff else 1
    return 0


def _same(a, b) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        try:
            fa, fb = float(a), float(b)
        except (TypeError, ValueError):
            return False
        return (math.isnan(fa) and math.isnan(fb)) or fa == fb
    if isinstance(a, bool) or isinstance(b, bool):
        return bool(a) == bool(b)
    return str(a) == str(b) or (a in ("", None) and b in ("", None))


def cmd_export(args) -> int:
    from flightlab.campaign.report import replay_command
    from flightlab.campaign.sampling import sample_run, write_scenario

    spec = _load(args.campaign, args.seed)
    _check_index(spec, args.index)
    write_scenario(
        sample_run(spec, args.index), args.output, replay_command(args.campaign, args.index)
    )
    print(f"wrote {args.output}")
    return 0


def cmd_validate(args) -> int:
    from flightlab.campaign.sampling import SamplingError, sample_run

    _check_int("--draw", args.draw, 0)
    spec = _load(args.campaign)
    for i in range(min(args.draw, spec.runs)):
        try:
            sample_run(spec, i)
        except SamplingError:
            continue  # no admissible start: an "invalid" run, not a bad file
        except (TomlError, ValueError) as exc:
            raise UsageError(f"{spec.source}: run {i} draws a bad scenario: {exc}") from None
    print(
        f"{spec.name}: valid ({spec.runs} runs, seed {spec.seed}, fingerprint {spec.fingerprint()})"
    )
    return 0


def cmd_examples(args) -> int:
    for p in sorted(EXAMPLES.glob("*.toml")):
        spec = load_campaign(p)
        print(f"{p.stem:<24} {spec.runs:>6} runs  {spec.description}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="campaign", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run or resume a campaign")
    r.add_argument("campaign", help="campaign TOML file or shipped example name")
    r.add_argument("--out", help="results directory (default runs/campaign-<name>-seed<seed>)")
    r.add_argument("--runs", type=int, help="override the run count")
    r.add_argument("--seed", type=int, help="override the seed")
    r.add_argument("--workers", type=int, help="local processes (default: every core; 1 = serial)")
    r.add_argument("--ray-address", help="run on Ray: auto | host:port | ray://host:10001 | local")
    r.add_argument("--parquet", action="store_true", help="also write results.parquet")
    r.add_argument("--overwrite", action="store_true", help="discard stored results first")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument(
        "--allow-code-change",
        action="store_true",
        help="resume even though the flightvf/sim source changed since the stored runs",
    )
    r.set_defaults(func=cmd_run)

    p = sub.add_parser("report", help="write report.md and margins.png for a results directory")
    p.add_argument("directory")
    p.add_argument("--worst", type=int, default=10, help="worst cases to list per group")
    p.set_defaults(func=cmd_report)

    for name, func, help_ in (
        ("replay", cmd_replay, "run one run alone and print its row (compares with stored)"),
        ("export", cmd_export, "write one run as a scenario TOML file"),
    ):
        q = sub.add_parser(name, help=help_)
        q.add_argument("campaign")
        q.add_argument("--index", type=int, required=True)
        q.add_argument("--seed", type=int)
        if name == "export":
            q.add_argument("-o", "--output", required=True)
        q.set_defaults(func=func)

    v = sub.add_parser("validate", help="check a campaign file (and draw a few runs)")
    v.add_argument("campaign")
    v.add_argument("--draw", type=int, default=5, help="runs to draw as a check")
    v.set_defaults(func=cmd_validate)

    e = sub.add_parser("examples", help="list the shipped example campaigns")
    e.set_defaults(func=cmd_examples)
    return ap


def _sigterm(signum, frame):
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # SIGTERM stops like Ctrl-C: stored rows stay, workers are shut down, resume later.
    signal.signal(signal.SIGTERM, _sigterm)
    from flightlab.campaign.backends import BackendError

    try:
        return int(args.func(args) or 0)
    except (CampaignError, TomlError, UsageError, BackendError) as exc:
        print(f"campaign: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("campaign: interrupted; stored runs are kept, run again to resume", file=sys.stderr)
        return 130
    except OSError as exc:
        if exc.filename is None:
            raise
        print(f"campaign: {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 2
    except Exception as exc:
        from flightlab.campaign.store import StoreError

        if isinstance(exc, StoreError):
            print(f"campaign: {exc}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())
