"""Headless pictures: TinyRenderer frames to PNG, animations (GIF; MP4 when the
ffmpeg plugin is installed) via imageio, and a trajectory plot via matplotlib.

    rec = Recorder(world, fps=20)          # a frame every 1/fps simulated seconds
    for _ in range(n): world.step(); rec.poll()
    rec.save("run.gif"); plot_trajectory(rec.trajectory, "run.png", world.scenario)

TinyRenderer is software rendering (no GPU, no display), so it works in DIRECT mode.
"""

from __future__ import annotations

import math
import pathlib

import numpy as np
import pybullet as p

__all__ = ["Camera", "render_frame", "save_png", "Recorder", "plot_trajectory", "save_animation"]


class Camera:
    """A look-at camera: ``target`` (or the mean vehicle position when None), distance,
    yaw and pitch in degrees (PyBullet's debug-camera convention)."""

    def __init__(
        self,
        target=None,
        distance: float = 4.0,
        yaw: float = 30.0,
        pitch: float = -35.0,
        fov: float = 60.0,
        width: int = 480,
        height: int = 360,
    ) -> None:
        if width < 8 or height < 8:
            raise ValueError("width, height: at least 8 pixels")
        self.target = None if target is None else [float(x) for x in target]
        self.distance, self.yaw, self.pitch, self.fov = distance, yaw, pitch, fov
        self.width, self.height = int(width), int(height)


_TRAIL_COLORS = np.array(
    [[220, 30, 30], [30, 120, 220], [30, 160, 60], [200, 120, 0], [150, 40, 180]], dtype=np.uint8
)


def render_frame(world, camera: Camera | None = None, trails=None) -> np.ndarray:
    """One RGB frame (H, W, 3) uint8 of the world, rendered with the TinyRenderer.

    ``trails``: optional list (one per vehicle) of (K, 3) world points drawn over the
    image as coloured dots, with a ring at the last point (a 9 cm Crazyflie is a few
    pixels wide in an overview).
    """
    cam = camera or Camera()
    c = world.client
    _textured_ground(world)
    target = cam.target
    if target is None:
        target = np.mean([v._pos for v in world.vehicles], axis=0).tolist()
    view = p.computeViewMatrixFromYawPitchRoll(
        target, cam.distance, cam.yaw, cam.pitch, 0.0, 2, physicsClientId=c
    )
    proj = p.computeProjectionMatrixFOV(
        cam.fov, cam.width / cam.height, 0.05, 100.0, physicsClientId=c
    )
    _, _, rgba, _, _ = p.getCameraImage(
        cam.width,
        cam.height,
        view,
        proj,
        renderer=p.ER_TINY_RENDERER,
        flags=p.ER_NO_SEGMENTATION_MASK,
        physicsClientId=c,
    )
    img = np.asarray(rgba, dtype=np.uint8).reshape(cam.height, cam.width, 4)
    out = np.ascontiguousarray(img[:, :, :3])
    if trails:
        for i, pts in enumerate(trails):
            _draw_trail(out, np.asarray(pts, dtype=float), view, proj, _TRAIL_COLORS[i % 5])
    return out


def _project(points: np.ndarray, view, proj, width: int, height: int) -> np.ndarray:
    """Pixel coordinates (K, 2) of world points (OpenGL column-major matrices)."""
    V = np.asarray(view, dtype=float).reshape(4, 4).T
    P = np.asarray(proj, dtype=float).reshape(4, 4).T
    h = np.column_stack([points, np.ones(len(points))]) @ (P @ V).T
    w = np.where(np.abs(h[:, 3]) > 1e-9, h[:, 3], 1e-9)
    ndc = h[:, :2] / w[:, None]
    px = (ndc[:, 0] + 1.0) * 0.5 * width
    py = (1.0 - ndc[:, 1]) * 0.5 * height
    ok = h[:, 3] > 0.0  # in front of the camera
    return np.column_stack([px, py])[ok]


def _draw_trail(img: np.ndarray, pts: np.ndarray, view, proj, color) -> None:
    if len(pts) == 0:
        return
    H, W = img.shape[:2]
    uv = _project(pts, view, proj, W, H)
    if len(uv) == 0:
        return
    ij = np.round(uv).astype(int)
    inside = (ij[:, 0] >= 0) & (ij[:, 0] < W) & (ij[:, 1] >= 0) & (ij[:, 1] < H)
    tr = ij[inside]
    img[tr[:, 1], tr[:, 0]] = color
    x, y = np.round(uv[-1]).astype(int)
    yy, xx = np.ogrid[:H, :W]
    ring = np.abs(np.hypot(xx - x, yy - y) - 5.0) < 1.0
    img[ring] = color


def _textured_ground(world) -> None:
    """A checkered, visual-only floor (pybullet_data's plane: 50 m, 0.5 m squares),
    added at the first render so worlds that never render do not pay for loading it."""
    if getattr(world, "_floor", None) is not None or world.plane is None:
        return
    try:
        import pybullet_data  # noqa: PLC0415
    except ImportError:  # pragma: no cover
        world._floor = -1
        return
    d = pathlib.Path(pybullet_data.getDataPath())
    c = world.client
    vis = p.createVisualShape(
        p.GEOM_MESH,
        fileName=str(d / "plane100.obj"),
        meshScale=[0.25, 0.25, 1.0],
        physicsClientId=c,
    )
    z = (world.ground_z or 0.0) + 5e-3  # above the plain ground box (no z-fighting)
    world._floor = p.createMultiBody(0.0, -1, vis, basePosition=[0, 0, z], physicsClientId=c)
    tex = p.loadTexture(str(d / "checker_blue.png"), physicsClientId=c)
    p.changeVisualShape(world._floor, -1, textureUniqueId=tex, physicsClientId=c)


def save_png(frame: np.ndarray, path) -> pathlib.Path:
    import imageio.v3 as iio  # noqa: PLC0415

    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, frame)
    return path


def save_animation(frames, path, fps: float = 20.0) -> pathlib.Path:
    """Write frames as a GIF (pillow) or, for ``.mp4``, a video (needs imageio-ffmpeg)."""
    import imageio.v3 as iio  # noqa: PLC0415

    path = pathlib.Path(path)
    if not frames:
        raise ValueError("save_animation: no frames")
    path.parent.mkdir(parents=True, exist_ok=True)
    stack = np.stack(frames)
    if path.suffix.lower() == ".gif":
        iio.imwrite(path, stack, duration=1000.0 / fps, loop=0)
    elif path.suffix.lower() == ".mp4":
        try:
            iio.imwrite(path, stack, fps=fps, codec="libx264")
        except Exception as exc:  # imageio raises several types when ffmpeg is missing
            raise RuntimeError(
                f"writing {path.name} needs the ffmpeg plugin (pip install imageio-ffmpeg): {exc}"
            ) from exc
    else:
        raise ValueError(f"save_animation: use .gif or .mp4, not {path.suffix!r}")
    return path


class Recorder:
    """Collects vehicle positions every step it is polled and a frame at ``fps``."""

    def __init__(
        self,
        world,
        fps: float = 20.0,
        camera: Camera | None = None,
        frames: bool = True,
        trails: bool = True,
    ):
        if not fps > 0:
            raise ValueError("fps: must be > 0")
        self.world = world
        self.fps = fps
        self.camera = camera
        self.record_frames = frames
        self.trails = trails
        self.frames: list[np.ndarray] = []
        self.t: list[float] = []
        self.positions: list[np.ndarray] = []
        self._next_frame = world.t

    def poll(self) -> None:
        """Record the current state (call after each ``world.step``)."""
        w = self.world
        self.t.append(w.t)
        self.positions.append(np.array([v._pos for v in w.vehicles]))
        if self.record_frames and w.t >= self._next_frame - 1e-9:
            trails = None
            if self.trails:
                P = np.asarray(self.positions[:: max(1, len(self.positions) // 400)])
                trails = [P[:, i, :] for i in range(P.shape[1])] if len(P) else None
            self.frames.append(render_frame(w, self.camera, trails))
            self._next_frame += 1.0 / self.fps

    def run(self, duration: float) -> None:
        """Step the world for ``duration`` simulated seconds, recording as it goes."""
        for _ in range(max(0, round(duration / self.world.dt))):
            self.world.step()
            self.poll()

    @property
    def trajectory(self) -> dict:
        """{"t": (K,), "p": (K, n_vehicles, 3)}"""
        return {
            "t": np.asarray(self.t),
            "p": np.asarray(self.positions).reshape(-1, len(self.world.vehicles), 3),
        }

    def save(self, path) -> pathlib.Path:
        return save_animation(self.frames, path, self.fps)


def plot_trajectory(
    trajectory, path, scenario=None, title: str | None = None, labels=None
) -> pathlib.Path:
    """Top view (x, y) and altitude over time of every vehicle; obstacles (their
    surface samples at the last time) and the scenario's curve when given.
    ``labels`` names the trajectories (default "vehicle i")."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    t = np.asarray(trajectory["t"], dtype=float)
    P = np.asarray(trajectory["p"], dtype=float)
    if P.ndim == 2:
        P = P[:, None, :]
    fig, (ax, az) = plt.subplots(1, 2, figsize=(10, 4.5), gridspec_kw={"width_ratios": [1.3, 1]})
    if scenario is not None:
        t_end = float(t[-1]) if len(t) else 0.0
        try:
            s = np.linspace(0.0, 2.0 * math.pi, 400)
            C = np.asarray(scenario.curve.value(s, t_end))
            ax.plot(C[:, 0], C[:, 1], "k--", lw=0.8, label="curve")
        except Exception:  # noqa: BLE001 (a plot must not fail on an unusual curve)
            pass
        for o in scenario.obstacles:
            pts, _ = o.sample(t_end)
            ax.plot(
                pts[:, 0], pts[:, 1], ".", ms=1.5, color="0.35", label=f"{o.id} (t={t_end:.1f} s)"
            )
    for i in range(P.shape[1]):
        name = labels[i] if labels is not None else f"vehicle {i}"
        color = f"C{i % 10}"  # the same colour in both panels
        ax.plot(P[:, i, 0], P[:, i, 1], lw=1.2, color=color, label=name)
        az.plot(t, P[:, i, 2], lw=1.2, color=color)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(fontsize=7, loc="best")
    az.set_xlabel("t (s)")
    az.set_ylabel("z (m)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
