"""``flightvf-reproduce``: the paper's simulations (Sec. V-A, Figs. 1–3), both methods.

Runs every paper scenario with the safe field and with the baseline in the
kinematic runner, then writes into ``--out`` (default ``runs/reproduce``):

* ``results.md`` — the table (also printed): minimum true distance, minimum B,
  time below λ, max ‖dF/dt‖, path error in the last 10 s, collisions;
* ``metrics.json`` — the same numbers, machine-readable;
* ``<scenario>-trajectories.png`` — baseline beside the safe field (Figs. 1–3);
* ``<scenario>-series.png`` — ‖dF/dt‖, B and the true distance over time.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from flightvf.runner import RunResult, run_kinematic
from flightvf.scenario import Scenario, ScenarioError, builtin, load_scenario

__all__ = ["PAPER_SCENARIOS", "reproduce", "results_table", "with_spacing", "main"]

PAPER_SCENARIOS = ("paper-2d-static", "paper-2d-dynamic", "paper-3d-dynamic")
METHOD_ORDER = ("safe", "baseline")
_SCALAR_PARAMS = ("v_r", "k_G", "lam", "B_in", "B_in0", "k_B", "h")


def _load(name: str) -> Scenario:
    if name.endswith(".toml") and Path(name).exists():
        return load_scenario(name)
    return builtin(name)


def with_spacing(scenario: Scenario, spacing: float) -> Scenario:
    """The scenario with every obstacle re-sampled at ``spacing`` metres."""
    obstacles = [dataclasses.replace(o, spacing=spacing) for o in scenario.obstacles]
    return dataclasses.replace(scenario, obstacles=obstacles)


def reproduce(
    scenarios: Sequence[str | Scenario] = PAPER_SCENARIOS,
    methods: Sequence[str] = METHOD_ORDER,
    *,
    dt: float = 0.005,
    duration: float | None = None,
    out: str | Path | None = None,
    plots: bool = True,
    log=None,
    spacing: float | None = None,
    param_overrides: dict[str, float] | None = None,
) -> dict[str, dict[str, RunResult]]:
    """Run each scenario with each method; write figures and tables if ``out`` is given.

    ``spacing`` re-samples every obstacle (the margin the safe field keeps depends
    on the sample density, see docs/results/paper.md); ``param_overrides`` changes
    FieldParams fields (e.g. ``{"h": 0.1}``) in every scenario. Returns
    {scenario name: {method: RunResult}}.
    """
    results: dict[str, dict[str, RunResult]] = {}
    scs = [s if isinstance(s, Scenario) else _load(s) for s in scenarios]
    if spacing is not None:
        scs = [with_spacing(s, spacing) for s in scs]
    if param_overrides:
        scs = [dataclasses.replace(s, params=s.params.replace(**param_overrides)) for s in scs]
    out_dir = None if out is None else Path(out)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
    for sc in scs:
        results[sc.name] = {}
        for m in methods:
            res = run_kinematic(sc, m, dt=dt, duration=duration)
            results[sc.name][m] = res
            if log is not None:
                mt = res.metrics
                log(
                    f"{sc.name:18s} {m:8s} min dist {mt['min_true_distance']:+.3f} m  "
                    f"max|dF/dt| {mt['max_dFdt']:7.1f}  ({res.wall_time:.1f} s wall)"
                )
        if out_dir is not None and plots:
            from flightlab import plots as _plots

            _plots.plot_trajectories(sc, results[sc.name], out_dir / f"{sc.name}-trajectories.png")
            _plots.plot_time_series(sc.name, results[sc.name], out_dir / f"{sc.name}-series.png")
    if out_dir is not None:
        (out_dir / "results.md").write_text(results_table(results, dt=dt) + "\n")
        (out_dir / "metrics.json").write_text(json.dumps(_metrics_json(results, dt), indent=2))
    return results


def compact_png(src: str | Path, dst: str | Path, colors: int = 64) -> Path:
    """A palette (``colors``-colour) copy of a figure, a few times smaller, for README."""
    from PIL import Image

    dst = Path(dst)
    with Image.open(src) as im:
        im.convert("RGB").quantize(colors=colors).save(dst, optimize=True)
    return dst


def write_doc_figures(out: str | Path, figures: str | Path, names: Sequence[str]) -> list[Path]:
    """Compact copies ``paper_<scenario>_<kind>.png`` of the figures in ``out``."""
    figures = Path(figures)
    figures.mkdir(parents=True, exist_ok=True)
    written = []
    for name in names:
        for kind in ("trajectories", "series"):
            src = Path(out) / f"{name}-{kind}.png"
            if src.exists():
                stem = name.removeprefix("paper-").replace("-", "_")
                written.append(compact_png(src, figures / f"paper_{stem}_{kind}.png"))
    return written


def _metrics_json(results: dict[str, dict[str, RunResult]], dt: float) -> dict:
    return {
        name: {
            m: {
                **r.metrics,
                "duration": float(r.t[-1]),
                "dt": dt,
                "wall_time": r.wall_time,
                "lambda": r.lam,
            }
            for m, r in by_method.items()
        }
        for name, by_method in results.items()
    }


def results_table(results: dict[str, dict[str, RunResult]], dt: float | None = None) -> str:
    """The Markdown table of the run figures (one row per scenario and method)."""
    head = (
        "| scenario | method | duration [s] | min true distance [m] | min B [m²] "
        "| time below λ [s] | max ‖dF/dt‖ [m/s²] | path error last 10 s, mean / max [m] "
        "| collisions |"
    )
    rows = [head, "|" + "---|" * 9]
    lam = None
    for name, by_method in results.items():
        for m, r in by_method.items():
            mt = r.metrics
            lam = r.lam
            rows.append(
                f"| {name} | {m} | {r.t[-1]:.0f} | {mt['min_true_distance']:.3f} "
                f"| {mt['min_B']:.4f} | {mt['time_below_lambda']:.2f} | {mt['max_dFdt']:.1f} "
                f"| {mt['path_error_last10s']:.3f} / {mt['path_error_last10s_max']:.3f} "
                f"| {mt['collisions']} |"
            )
    note = []
    if lam is not None:
        note.append(f"λ = {lam:g} m")
    if dt is not None:
        note.append(f"RK4, dt = {dt:g} s")
    if note:
        rows.append("")
        rows.append(", ".join(note) + "; distances to the true geometry; B on the surface samples.")
    return "\n".join(rows)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="flightvf-reproduce",
        description="Reproduce the paper's simulations: safe field vs baseline (Figs. 1-3).",
    )
    ap.add_argument("--out", default="runs/reproduce", help="output directory")
    ap.add_argument(
        "--scenarios",
        default=",".join(PAPER_SCENARIOS),
        help="comma-separated builtin names or .toml paths",
    )
    ap.add_argument("--methods", default=",".join(METHOD_ORDER), help="safe,baseline")
    ap.add_argument("--dt", type=float, default=0.005, help="RK4 step [s]")
    ap.add_argument("--duration", type=float, default=None, help="override durations [s]")
    ap.add_argument("--spacing", type=float, default=None, help="re-sample obstacles [m]")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a field parameter in every scenario, e.g. --set h=0.1 (repeatable)",
    )
    ap.add_argument("--no-plots", action="store_true", help="tables only")
    ap.add_argument(
        "--doc-figures", default=None, help="also write compact paper_*.png copies here"
    )
    args = ap.parse_args(argv)
    names = [s for s in args.scenarios.split(",") if s]
    methods = [m for m in args.methods.split(",") if m]
    for opt in ("dt", "duration", "spacing"):
        v = getattr(args, opt)
        if v is not None and not v > 0:
            ap.error(f"--{opt} must be > 0")
    overrides = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep or key not in _SCALAR_PARAMS:
            ap.error(
                f"--set {item!r}: expected NAME=VALUE with NAME in {', '.join(_SCALAR_PARAMS)}"
            )
        try:
            overrides[key] = float(value)
        except ValueError:
            ap.error(f"--set {item!r}: {value!r} is not a number")
    t0 = time.perf_counter()
    try:
        results = reproduce(
            names,
            methods,
            dt=args.dt,
            duration=args.duration,
            out=args.out,
            plots=not args.no_plots,
            spacing=args.spacing,
            param_overrides=overrides,
            log=lambda s: print(s, file=sys.stderr, flush=True),
        )
    except (ScenarioError, ValueError) as e:
        print(f"flightvf-reproduce: {e}", file=sys.stderr)
        return 2
    if args.doc_figures and not args.no_plots:
        write_doc_figures(args.out, args.doc_figures, list(results))
    print(results_table(results, dt=args.dt))
    print(
        f"\nwrote {Path(args.out) / 'results.md'} and figures in {time.perf_counter() - t0:.0f} s",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
