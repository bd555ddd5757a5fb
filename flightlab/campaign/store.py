"""Campaign results on disk: one CSV row per run, appended as runs finish; resumable.

Layout of a campaign directory::

    campaign.toml     the campaign as run (seed and all), for replay commands
    meta.json         name, seed, fingerprint (what determines each run's result)
    results.csv       one row per finished run, flushed as it arrives
    results.parquet   the same table (written at the end when asked, or by ``export``)

CSV is the journal because appending a row is atomic enough: if the process is
killed mid-write, the torn last line is cut off on reopening and that run is
simply done again. ``pandas.read_csv(results.csv)`` opens it directly.
"""

from __future__ import annotations

import csv
import json
import math
import os
import pathlib
from collections.abc import Iterable

from flightlab.campaign.sampling import SAMPLING_VERSION
from flightlab.campaign.spec import CampaignSpec

# Column order of results.csv (records may not hold extra keys).
COLUMNS = [
    "index",
    "status",
    "error",
    "mode",
    "method",
    "dimension",
    "agents",
    "curve_kind",
    "n_obstacles",
    "duration",
    "v_r",
    "lam",
    "h",
    "k_B",
    "k_G",
    "noise",
    "velocity_noise",
    "dropout",
    "max_obstacle_speed",
    "speed_ratio",
    "assumption3_declared",
    "psi_T_max",
    "assumption3_measured",
    "assumption_broken",
    "min_true_distance",
    "min_point_distance",
    "margin",
    "min_B",
    "lambda_violation",
    "collision",
    "min_agent_distance",
    "body_min_distance",
    "body_contact",
    "left_safe_set",
    "time_below_lambda",
    "path_error",
    "max_dFdt",
    "max_speed",
    "speed_limit",
    "steps",
    "airframe",
    "margin_mode",
    "vehicle_margin_max",
    "laps",
    "envelope",
    "wall_time",
    # the sensor model ([sensor] model) and, for the lidar and the tracked models, what
    # their tracker did
    "sensor_model",
    "lidar_scans",
    "lidar_returns_median",
    "cloud_tracks_max",
    "cloud_created",
    "cloud_gated",
    "tracked_updates",
    "tracked_gated",
    "tracked_speed_gated",
    "tracked_restarted",
    "point_velocity_rmse",
]
BOOL_COLUMNS = (
    "lambda_violation",
    "collision",
    "body_contact",
    "left_safe_set",
    "assumption_broken",
)
TEXT_COLUMNS = (
    "sensor_model",
    "airframe",
    "margin_mode",
    "envelope",
    "status",
    "error",
    "mode",
    "method",
    "curve_kind",
    "assumption3_declared",
    "assumption3_measured",
)
# Columns that legitimately differ between two executions of the same run.
NONDETERMINISTIC = ("wall_time",)


# Source that computes a run's row (not the CLI, the store, the report, plots, MAVLink).
_CAMPAIGN_CODE = (
    "spec.py",
    "sampling.py",
    "execute.py",
    "rows.py",
    "sensor.py",
    "sitl.py",
    "tomlio.py",
)
_NOT_RUN_CODE = ("plots.py", "reproduce", "__main__.py")


def _run_sources(mode: str) -> list[pathlib.Path]:
    import flightvf

    pkg = pathlib.Path(flightvf.__file__).parent
    files = [f for f in sorted(pkg.glob("*.py")) if not f.name.startswith(_NOT_RUN_CODE)]
    campaign = pathlib.Path(__file__).parent
    files += [campaign / name for name in _CAMPAIGN_CODE]
    if mode == "sitl":
        files.append(campaign.parent / "fly.py")  # the in-process quadrotor flight
        # the lidar model's anonymous tracker and its velocity truth
        files += sorted((pkg / "estimation").glob("*.py"))
        files.append(campaign.parent / "reproduce_sensing.py")
        import sim

        root = pathlib.Path(sim.__file__).parent
        files += sorted(root.glob("*.py"))
        files += sorted(
            f
            for f in (root / "airframes").rglob("*")
            if f.is_file() and f.suffix in (".py", ".toml", ".urdf")
        )
    return files


def code_fingerprint(mode: str = "kinematic") -> str:
    """Hash of the source that computes a run (the field, runner, scenario, sampling; sim).

    Stored results are only comparable with results of the same code: a changed
    field, runner or simulator changes the rows of the same (campaign, seed, index).
    """
    import hashlib

    h = hashlib.sha256()
    for path in _run_sources(mode):
        if path.exists():
            h.update(path.name.encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


class StoreError(RuntimeError):
    """The output directory holds a different campaign."""


def _cell(v) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    if v is None:
        return ""
    return str(v)


class ResultStore:
    """Append-only results of one campaign in ``directory``."""

    def __init__(
        self,
        directory: str | os.PathLike,
        spec: CampaignSpec,
        *,
        overwrite: bool = False,
        allow_code_change: bool = False,
    ):
        self.dir = pathlib.Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.spec = spec
        self.csv_path = self.dir / "results.csv"
        self.meta_path = self.dir / "meta.json"
        meta = {"name": spec.name, "seed": spec.seed, "fingerprint": spec.fingerprint()}
        meta["sampling_version"] = SAMPLING_VERSION
        meta["code"] = code_fingerprint(spec.mode)
        if overwrite:
            for p in (self.csv_path, self.meta_path, self.dir / "results.parquet"):
                p.unlink(missing_ok=True)
        if self.meta_path.exists():
            old = json.loads(self.meta_path.read_text())
            if old.get("sampling_version") != SAMPLING_VERSION:
                raise StoreError(
                    f"{self.dir} was written by campaign sampling version "
                    f"{old.get('sampling_version')}, this is {SAMPLING_VERSION}: its runs would "
                    "not be reproduced. Use another --out or --overwrite."
                )
            if (old.get("fingerprint"), old.get("seed")) != (meta["fingerprint"], meta["seed"]):
                raise StoreError(
                    f"{self.dir} holds results of another campaign "
                    f"({old.get('name')!r}, seed {old.get('seed')}, fingerprint "
                    f"{old.get('fingerprint')}); this one is {spec.name!r}, seed {spec.seed}, "
                    f"fingerprint {meta['fingerprint']}. Use another --out or --overwrite."
                )
            if old.get("code") != meta["code"] and not allow_code_change:
                raise StoreError(
                    f"{self.dir} holds results computed by other code (source hash "
                    f"{old.get('code')}, now {meta['code']}): resuming would mix two versions. "
                    "Use another --out, --overwrite, or --allow-code-change to mix them anyway."
                )
            if old.get("code") != meta["code"]:
                meta["code_history"] = old.get("code_history", []) + [old.get("code")]
        self.meta_path.write_text(json.dumps(meta, indent=1) + "\n")
        (self.dir / "campaign.toml").write_text(spec.to_toml())
        self._repair()
        self._done = self._read_indices()
        self._fh = None

    def _repair(self) -> None:
        """Cut a torn last line (the process died mid-write) so the file stays parseable."""
        if not self.csv_path.exists():
            return
        data = self.csv_path.read_bytes()
        if data and not data.endswith(b"\n"):
            cut = data.rfind(b"\n") + 1
            with open(self.csv_path, "r+b") as fh:
                fh.truncate(cut)

    def _read_indices(self) -> set[int]:
        if not self.csv_path.exists() or self.csv_path.stat().st_size == 0:
            return set()
        with open(self.csv_path, newline="") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames != COLUMNS:
                raise StoreError(f"{self.csv_path}: unexpected columns {reader.fieldnames}")
            return {int(row["index"]) for row in reader}

    @property
    def done(self) -> set[int]:
        """Indices already stored (they are not run again)."""
        return set(self._done)

    def pending(self, runs: int) -> list[int]:
        return [i for i in range(runs) if i not in self._done]

    def append(self, records: Iterable[dict]) -> None:
        """Store finished runs (each flushed to disk at once); duplicates are ignored."""
        if self._fh is None:
            new = not self.csv_path.exists() or self.csv_path.stat().st_size == 0
            self._fh = open(self.csv_path, "a", newline="")
            self._writer = csv.DictWriter(self._fh, fieldnames=COLUMNS, lineterminator="\n")
            if new:
                self._writer.writeheader()
        for rec in records:
            if rec["index"] in self._done:
                continue
            self._writer.writerow({k: _cell(rec.get(k)) for k in COLUMNS})
            self._done.add(int(rec["index"]))
        self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
            self._fh = None

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def frame(self):
        return load_results(self.dir)

    def write_parquet(self) -> pathlib.Path:
        path = self.dir / "results.parquet"
        self.frame().to_parquet(path, index=False)
        return path


def load_results(directory: str | os.PathLike):
    """The results of a campaign directory as a pandas DataFrame sorted by run index."""
    import pandas as pd

    d = pathlib.Path(directory)
    csv_path = d / "results.csv"
    if csv_path.exists():
        text_cols = {c: str for c in TEXT_COLUMNS}
        df = pd.read_csv(csv_path, keep_default_na=False, na_values=["nan", ""], dtype=text_cols)
    elif (d / "results.parquet").exists():
        df = pd.read_parquet(d / "results.parquet")
    else:
        raise FileNotFoundError(f"no results.csv or results.parquet in {d}")
    for col in BOOL_COLUMNS:
        if col in df and df[col].dtype == object:
            df[col] = df[col].map({"True": True, "False": False, True: True, False: False})
    for col in TEXT_COLUMNS:
        if col in df:
            df[col] = df[col].fillna("").astype(str)
    return df.drop_duplicates("index").sort_values("index").reset_index(drop=True)
