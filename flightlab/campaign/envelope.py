"""The envelope picture: λ-violation rate over (v_r, obstacle speed), before and after.

Reads campaign result directories (``results.csv``) of quadrotor-mode runs and bins
them by the field's speed v_r and the obstacles' peak surface speed; each cell shows
the share of runs that violated λ (and how many runs it holds). Two or more
directories give panels side by side on one colour scale, e.g. the same draws flown
with ``sitl.margin = "none"`` and ``"approach"``.

    python -m flightlab.campaign.envelope runs/cf2x-none runs/cf2x-approach \\
        --labels "paper's field" "lag margin" --out docs/figures/envelope_cf2x.png
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

__all__ = ["envelope_table", "envelope_figure", "main"]


def envelope_table(df, v_bins: np.ndarray, o_bins: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rate, count) arrays (len(o_bins) − 1, len(v_bins) − 1) of λ violations per cell."""
    ok = df[df["status"] == "ok"]
    vi = np.digitize(ok["v_r"].to_numpy(float), v_bins) - 1
    oi = np.digitize(ok["max_obstacle_speed"].to_numpy(float), o_bins) - 1
    viol = ok["lambda_violation"].astype(bool).to_numpy()
    shape = (len(o_bins) - 1, len(v_bins) - 1)
    count = np.zeros(shape, dtype=int)
    bad = np.zeros(shape, dtype=int)
    inside = (vi >= 0) & (vi < shape[1]) & (oi >= 0) & (oi < shape[0])
    np.add.at(count, (oi[inside], vi[inside]), 1)
    np.add.at(bad, (oi[inside], vi[inside]), viol[inside].astype(int))
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = np.where(count > 0, bad / np.maximum(count, 1), np.nan)
    return rate, count


def envelope_figure(dirs, labels, out, title: str = "", first: int | None = None) -> pathlib.Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from flightlab.campaign.store import load_results

    frames = [load_results(d) for d in dirs]
    if first is not None:  # the same draws in every panel
        frames = [f[f["index"] < first] for f in frames]
    v_hi = max(float(f["v_r"].max()) for f in frames)
    o_hi = max(float(f["max_obstacle_speed"].max()) for f in frames)
    v_bins = np.linspace(0.5, max(v_hi, 0.6) + 1e-9, 7)
    o_bins = np.linspace(0.0, max(o_hi, 0.1) + 1e-9, 7)
    fig, axs = plt.subplots(
        1, len(frames), figsize=(4.6 * len(frames) + 1.0, 4.2), squeeze=False, layout="constrained"
    )
    im = None
    for k_ax, (ax, df, label) in enumerate(zip(axs[0], frames, labels)):
        rate, count = envelope_table(df, v_bins, o_bins)
        im = ax.pcolormesh(v_bins, o_bins, rate, vmin=0.0, vmax=1.0, cmap="Reds")
        for i in range(count.shape[0]):
            for j in range(count.shape[1]):
                if count[i, j]:
                    x = 0.5 * (v_bins[j] + v_bins[j + 1])
                    y = 0.5 * (o_bins[i] + o_bins[i + 1])
                    ax.text(x, y, f"{rate[i, j]:.0%}\n{count[i, j]}", ha="center", va="center",
                            fontsize=7)  # fmt: skip
        n = int((df["status"] == "ok").sum())
        k = int(df.loc[df["status"] == "ok", "lambda_violation"].astype(bool).sum())
        ax.set_title(f"{label}: {k} of {n} violate λ")
        ax.set_xlabel("v_r [m/s]")
        if k_ax == 0:
            ax.set_ylabel("obstacle peak surface speed [m/s]")
    fig.colorbar(im, ax=axs[0].tolist(), label="λ-violation rate (cell: rate, runs)")
    if title:
        fig.suptitle(title)
    out = pathlib.Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", help="campaign result directories")
    ap.add_argument("--labels", nargs="+", help="one label per directory")
    ap.add_argument("--out", required=True)
    ap.add_argument("--title", default="")
    ap.add_argument("--first", type=int, default=None, help="only runs with index < FIRST")
    a = ap.parse_args(argv)
    labels = a.labels or [pathlib.Path(d).name for d in a.dirs]
    if len(labels) != len(a.dirs):
        print("envelope: --labels: one per directory", file=sys.stderr)
        return 2
    for d in a.dirs:
        if not (pathlib.Path(d) / "results.csv").is_file():
            print(f"envelope: {d}: no results.csv", file=sys.stderr)
            return 2
    print(envelope_figure(a.dirs, labels, a.out, a.title, a.first))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
