"""One range-sensor scan (lidar or depth camera), shared by ``sensors`` and ``depth_camera``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LidarScan"]


@dataclass(frozen=True)
class LidarScan:
    """One scan at time t from ``origin`` (a lidar's or a depth camera's): hit
    points (K, 3), world (noisy, as measured), the PyBullet body each return hit
    (K,) (obstacles, the ground, other vehicles: truth, for evaluation), the
    same returns in the vehicle's body frame FLU ``points_body`` (what the
    sensor reports), and the vehicle's pose at the scan time (``vehicle_pos``,
    ``vehicle_quat`` xyzw, truth). ``max_range`` is the sensor's range."""

    t: float
    origin: np.ndarray
    hits: np.ndarray
    body_ids: np.ndarray
    points_body: np.ndarray | None = None
    vehicle_pos: np.ndarray | None = None
    vehicle_quat: np.ndarray | None = None
    max_range: float = 0.0
    kind: str = "lidar"
