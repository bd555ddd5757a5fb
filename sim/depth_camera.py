"""A depth camera on the vehicle: PyBullet's depth image -> points in the body frame.

The camera looks along the body's x axis (forward), rotated by ``yaw_deg`` and
pitched by ``pitch_deg`` (positive: nose up), from ``mount`` (body frame, m).
Several cameras with ``yaw_offsets_deg`` make a ring (e.g. four at 0/90/180/270
for all-round coverage). PyBullet renders with the tiny (CPU) renderer, so it
works headless.

From the OpenGL depth buffer value b ∈ [0, 1] the depth along the optical axis
is z = f·n / (f − (f − n)·b) (near n, far f). A pixel (u, v) with normalised
image coordinates x_n = (2u + 1)/W − 1, y_n = 1 − (2v + 1)/H becomes the ray
(1, −x_n·tan(α_h/2), y_n·tan(α_v/2)) in the camera's FLU frame (x forward), and
the point is z times that ray. Pixels at the far plane (b ≈ 1) are no return.
Noise grows with the square of the depth like a stereo/structured-light
sensor's: σ(z) = ``std`` + ``std_quadratic``·z²; each pixel is lost with
probability ``dropout``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.scan import LidarScan

__all__ = ["DepthCameraConfig", "render_depth", "camera_rays"]


@dataclass(frozen=True)
class DepthCameraConfig:
    """Image size (pixels), vertical field of view (deg; horizontal from the aspect
    ratio), near/far range (m), rate (Hz), noise and dropouts, mount and pointing."""

    width: int = 64
    height: int = 48
    # vertical, as PyBullet takes it; at 4:3 the horizontal is 72.9 deg (a D435 is 87 x 58
    # at 16:9)
    fov_deg: float = 58.0
    near: float = 0.1
    far: float = 6.0
    rate: float = 15.0
    std: float = 0.0
    std_quadratic: float = 0.0
    dropout: float = 0.0
    pitch_deg: float = 0.0
    yaw_offsets_deg: tuple = (0.0,)
    mount: tuple = (0.05, 0.0, 0.0)
    stride: int = 1  # keep every stride-th pixel in each direction

    def __post_init__(self) -> None:
        if self.width < 2 or self.height < 2:
            raise ValueError("width, height: must be >= 2")
        if self.width * self.height * len(self.yaw_offsets_deg) > 1_000_000:
            raise ValueError("depth camera: too many pixels")
        if not 1.0 <= self.fov_deg <= 170.0:
            raise ValueError(f"fov_deg: must be in [1, 170], got {self.fov_deg!r}")
        if not 0.0 < self.near < self.far:
            raise ValueError(f"near, far: need 0 < near < far, got {self.near}, {self.far}")
        if not (math.isfinite(self.rate) and self.rate > 0.0):
            raise ValueError(f"rate: must be > 0, got {self.rate!r}")
        for k in ("std", "std_quadratic"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{k}: must be >= 0, got {v!r}")
        if not 0.0 <= self.dropout <= 1.0:
            raise ValueError(f"dropout: must be in [0, 1], got {self.dropout!r}")
        if not self.yaw_offsets_deg:
            raise ValueError("yaw_offsets_deg: need at least one camera")
        if self.stride < 1:
            raise ValueError("stride: must be >= 1")

    @property
    def hfov_deg(self) -> float:
        t = math.tan(math.radians(self.fov_deg) / 2.0) * self.width / self.height
        return math.degrees(2.0 * math.atan(t))


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def camera_rays(cfg: DepthCameraConfig) -> np.ndarray:
    """Per pixel (H, W, 3): the ray in the camera frame (x forward, y left, z up)
    whose x component is 1, so depth z times it is the point."""
    W, H = cfg.width, cfg.height
    tv = math.tan(math.radians(cfg.fov_deg) / 2.0)
    th = tv * W / H
    xn = (2.0 * np.arange(W) + 1.0) / W - 1.0
    yn = 1.0 - (2.0 * np.arange(H) + 1.0) / H
    X, Y = np.meshgrid(xn, yn)
    return np.stack([np.ones_like(X), -X * th, Y * tv], axis=-1)


def render_depth(
    client: int, t: float, pos: np.ndarray, quat_xyzw: np.ndarray, cfg: DepthCameraConfig, rng
) -> LidarScan:
    """One depth frame (all cameras of the ring) from a vehicle at (pos, quat) at t:
    returns in the body frame and the world frame, with the body each pixel saw."""
    import pybullet as p  # noqa: PLC0415

    from sim.state import quat_to_matrix  # noqa: PLC0415

    R = np.array(quat_to_matrix(*quat_xyzw)).reshape(3, 3)
    pos = np.asarray(pos, dtype=float)
    mount = np.asarray(cfg.mount, dtype=float)
    rays = camera_rays(cfg)[:: cfg.stride, :: cfg.stride].reshape(-1, 3)
    proj = p.computeProjectionMatrixFOV(
        cfg.fov_deg, cfg.width / cfg.height, cfg.near, cfg.far, physicsClientId=client
    )
    n, f = cfg.near, cfg.far
    pts_b, bodies = [], []
    for yaw in cfg.yaw_offsets_deg:
        R_cb = _rot_z(math.radians(yaw)) @ _rot_y(-math.radians(cfg.pitch_deg))  # camera -> body
        eye_b = _rot_z(math.radians(yaw)) @ mount
        eye = pos + R @ eye_b
        fwd = R @ R_cb[:, 0]
        up = R @ R_cb[:, 2]
        view = p.computeViewMatrix(
            eye.tolist(), (eye + fwd).tolist(), up.tolist(), physicsClientId=client
        )
        _, _, _, depth, seg = p.getCameraImage(
            cfg.width,
            cfg.height,
            view,
            proj,
            renderer=p.ER_TINY_RENDERER,
            physicsClientId=client,
        )
        b = np.asarray(depth, dtype=float).reshape(cfg.height, cfg.width)
        s = np.asarray(seg, dtype=np.int64).reshape(cfg.height, cfg.width)
        b = b[:: cfg.stride, :: cfg.stride].reshape(-1)
        s = s[:: cfg.stride, :: cfg.stride].reshape(-1)
        z = f * n / (f - (f - n) * b)
        keep = (b < 1.0 - 1e-6) & (z < f * 0.999)
        if cfg.dropout > 0.0:
            keep &= rng.random(len(z)) >= cfg.dropout
        z = z[keep]
        if cfg.std > 0.0 or cfg.std_quadratic > 0.0:
            z = z + (cfg.std + cfg.std_quadratic * z * z) * rng.standard_normal(len(z))
        pc = z[:, None] * rays[keep]
        pts_b.append(eye_b + pc @ R_cb.T)
        # segmentation: objectUid + (linkIndex + 1) << 24; -1 is background
        bodies.append(np.where(s[keep] >= 0, s[keep] & ((1 << 24) - 1), -1))
    pb = np.concatenate(pts_b) if pts_b else np.zeros((0, 3))
    return LidarScan(
        t=t,
        origin=pos + R @ mount,
        hits=pos + pb @ R.T,
        body_ids=np.concatenate(bodies).astype(int),
        points_body=pb,
        vehicle_pos=pos.copy(),
        vehicle_quat=np.asarray(quat_xyzw, dtype=float).copy(),
        max_range=cfg.far,
        kind="depth",
    )
