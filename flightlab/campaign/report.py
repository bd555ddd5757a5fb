"""Campaign report: violation counts with a Clopper–Pearson bound, margins, worst cases.

The bound: with k violations in n independent runs, the exact (Clopper–Pearson)
one-sided 95 % upper confidence bound on the violation probability is the
0.95 quantile of Beta(k + 1, n − k) (1 when k = n). For k = 0 it is
1 − 0.05^(1/n) ≈ 3/n, the "rule of three".

Runs that broke Assumption 3 (obstacles faster than v_r by their label, or
‖Ψ_T^h‖ > v_r measured while avoiding) are counted apart from the runs that
kept it: the theorem promises nothing for the former, so their violations are
findings about the method's limits, not counterexamples.
"""

from __future__ import annotations

import math
import pathlib
import shlex

import numpy as np

CONFIDENCE = 0.95


def clopper_pearson_upper(k: int, n: int, confidence: float = CONFIDENCE) -> float:
    """One-sided exact upper confidence bound on a binomial rate (k successes of n)."""
    # Beta's quantile is the inverse regularised incomplete beta function: the same
    # numbers as scipy.stats.beta.ppf without importing scipy.stats (~0.8 s, every report).
    from scipy.special import betaincinv

    if n <= 0:
        return 1.0
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if k == n:
        return 1.0
    return float(betaincinv(k + 1, n - k, confidence))


def _group_row(name: str, g) -> dict:
    n = int(len(g))
    k = int(g["lambda_violation"].sum()) if n else 0
    return {
        "group": name,
        "runs": n,
        "lambda_violations": k,
        "collisions": int(g["collision"].sum()) if n else 0,
        "left_safe_set": int(g["left_safe_set"].sum()) if n else 0,
        "rate": k / n if n else math.nan,
        "upper95": clopper_pearson_upper(k, n) if n else math.nan,
        "min_margin": float(g["margin"].min()) if n else math.nan,
    }


def summarize(df) -> dict:
    """Numbers of the report (also what the benchmark and the tests read)."""
    ok = df[df["status"] == "ok"]
    kept = ok[~ok["assumption_broken"].astype(bool)]
    broke = ok[ok["assumption_broken"].astype(bool)]
    groups = [
        _group_row("all completed runs", ok),
        _group_row("kept Assumption 3", kept),
        _group_row("broke Assumption 3", broke),
    ]
    # Quadrotor runs carry the vehicle envelope, labelled from the draw before the flight
    # (flightlab.campaign.sitl.envelope_label): those outside are counted apart.
    if "envelope" in ok.columns and ok["envelope"].fillna("").astype(str).str.len().any():
        env = ok["envelope"].fillna("").astype(str)
        inside = ok[(env == "in") & ~ok["assumption_broken"].astype(bool)]
        groups.append(_group_row("in the vehicle envelope (and Assumption 3)", inside))
        groups.append(_group_row("outside the vehicle envelope", ok[env.str.startswith("out")]))
    path = ok["path_error"].replace([np.inf, -np.inf], np.nan).dropna()
    return {
        "runs": int(len(df)),
        "completed": int(len(ok)),
        "errors": int((df["status"] == "error").sum()),
        "invalid": int((df["status"] == "invalid").sum()),
        "groups": groups,
        "kept": groups[1],
        "broke": groups[2],
        "path_error_median": float(path.median()) if len(path) else math.nan,
        "path_error_p95": float(path.quantile(0.95)) if len(path) else math.nan,
        "margin_quantiles": {
            q: float(ok["margin"].quantile(q)) if len(ok) else math.nan
            for q in (0.0, 0.01, 0.05, 0.5)
        },
    }


def replay_command(campaign_file: str | pathlib.Path, index: int) -> str:
    return f"campaign replay {shlex.quote(str(campaign_file))} --index {int(index)}"


def export_command(campaign_file: str | pathlib.Path, index: int, out: str) -> str:
    return (
        f"campaign export {shlex.quote(str(campaign_file))} --index {int(index)} "
        f"-o {shlex.quote(out)}"
    )


def margin_histogram(df, path: str | pathlib.Path, title: str = "") -> pathlib.Path:
    """PNG histogram of min(true distance) − λ per run, split by the Assumption 3 label."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = df[df["status"] == "ok"]
    kept = ok[~ok["assumption_broken"].astype(bool)]["margin"].to_numpy()
    broke = ok[ok["assumption_broken"].astype(bool)]["margin"].to_numpy()
    allm = np.concatenate([kept, broke])
    allm = allm[np.isfinite(allm)]
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    if len(allm):
        lo, hi = min(float(allm.min()), 0.0), float(allm.max())
        bins = np.linspace(lo, hi if hi > lo else lo + 1e-3, 50)
        if len(kept):
            ax.hist(kept[np.isfinite(kept)], bins=bins, alpha=0.75, label="kept Assumption 3")
        if len(broke):
            ax.hist(broke[np.isfinite(broke)], bins=bins, alpha=0.75, label="broke Assumption 3")
    ax.axvline(0.0, color="k", lw=1.0, ls="--", label="λ (margin 0)")
    ax.set_xlabel("minimum margin  min_t d_true(p, O) − λ  [m]")
    ax.set_ylabel("runs")
    ax.set_title(title or "Minimum safety margin per run")
    ax.legend()
    fig.tight_layout()
    path = pathlib.Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def _fmt(x, digits: int = 4) -> str:
    if isinstance(x, float):
        if math.isnan(x):
            return "–"
        return f"{x:.{digits}g}" if abs(x) < 1e-3 and x != 0 else f"{x:.{digits}f}"
    return str(x)


def write_report(directory: str | pathlib.Path, spec=None, worst: int = 10) -> pathlib.Path:
    """Write report.md, margins.png and worst/run-<i>.toml into a campaign directory."""
    from flightlab.campaign.sampling import sample_run, write_scenario
    from flightlab.campaign.spec import load_campaign
    from flightlab.campaign.store import load_results

    d = pathlib.Path(directory)
    campaign_file = d / "campaign.toml"
    if spec is None:
        spec = load_campaign(campaign_file)
    df = load_results(d)
    s = summarize(df)
    margin_histogram(df, d / "margins.png", f"{spec.name}: minimum margin per run")

    lines = [
        f"# Campaign `{spec.name}`",
        "",
        f"Seed {spec.seed}, {s['runs']} runs stored of {spec.runs} ({spec.mode} mode, "
        f"method `{spec.method}`, fingerprint `{spec.fingerprint()}`). "
        f"{s['completed']} completed, {s['errors']} errors, {s['invalid']} without an "
        "admissible start.",
        "",
        "A λ violation is min over the run of the distance to the *true* obstacle geometry "
        "below λ; a collision is that distance ≤ 0; 'left S^h' is min B < 0 for the points "
        "the field saw. The bound is the one-sided 95 % Clopper–Pearson upper bound on the "
        "λ-violation rate.",
        "",
        "| group | runs | λ violations | collisions | left S^h | rate | 95 % upper bound "
        "| min margin [m] |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for g in s["groups"]:
        lines.append(
            f"| {g['group']} | {g['runs']} | {g['lambda_violations']} | {g['collisions']} | "
            f"{g['left_safe_set']} | {_fmt(g['rate'])} | {_fmt(g['upper95'])} | "
            f"{_fmt(g['min_margin'])} |"
        )
    q = s["margin_quantiles"]
    lines += [
        "",
        f"Margin quantiles (completed runs): min {_fmt(q[0.0])}, 1 % {_fmt(q[0.01])}, "
        f"5 % {_fmt(q[0.05])}, median {_fmt(q[0.5])} m. Histogram: `margins.png`.",
        "",
        f"Path error (runner's `path_error_last10s`): median {_fmt(s['path_error_median'])} m, "
        f"95th percentile {_fmt(s['path_error_p95'])} m.",
        "",
    ]
    ok = df[df["status"] == "ok"].sort_values(["margin", "index"])
    if len(ok) and {"dimension", "agents", "curve_kind"} <= set(ok.columns):
        lines += [
            "## By family",
            "",
            "| dimension | agents | curve | runs | broke A3 | λ violations | collisions "
            "| min margin [m] |",
            "|---:|---:|---|---:|---:|---:|---:|---:|",
        ]
        for (dim, agents, kind), g in ok.groupby(["dimension", "agents", "curve_kind"]):
            lines.append(
                f"| {dim} | {agents} | {kind} | {len(g)} | {int(g['assumption_broken'].sum())} | "
                f"{int(g['lambda_violation'].sum())} | {int(g['collision'].sum())} | "
                f"{_fmt(float(g['margin'].min()))} |"
            )
        lines.append("")
    for label, part in (
        ("kept Assumption 3", ok[~ok["assumption_broken"].astype(bool)]),
        ("broke Assumption 3", ok[ok["assumption_broken"].astype(bool)]),
    ):
        if not len(part):
            continue
        lines += [
            f"## Worst {min(worst, len(part))} runs that {label}",
            "",
            "| run | margin [m] | min true dist [m] | left S^h | peak obstacle speed / v_r "
            "| max ‖Ψ_T‖ [m/s] | replay |",
            "|---:|---:|---:|:-:|---:|---:|---|",
        ]
        for _, r in part.head(worst).iterrows():
            i = int(r["index"])
            out = d / "worst" / f"run-{i}.toml"
            cmd = replay_command(campaign_file, i)
            write_scenario(sample_run(spec, i), out, replay=cmd)
            lines.append(
                f"| {i} | {_fmt(float(r['margin']))} | {_fmt(float(r['min_true_distance']))} | "
                f"{'yes' if r['left_safe_set'] else 'no'} | {_fmt(float(r['speed_ratio']), 3)} | "
                f"{_fmt(float(r['psi_T_max']), 3)} | `{cmd}` (scenario `worst/run-{i}.toml`) |"
            )
        lines.append("")
    bad = df[df["status"] != "ok"]
    if len(bad):
        lines += [
            "## Runs that did not complete",
            "",
            "| run | status | message |",
            "|---:|---|---|",
        ]
        for _, r in bad.head(50).iterrows():
            msg = str(r["error"]).replace("|", "\\|")[:200]
            lines.append(f"| {int(r['index'])} | {r['status']} | {msg} |")
        if len(bad) > 50:
            lines.append(f"| … | | {len(bad) - 50} more in results.csv |")
        lines.append("")
    path = d / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
