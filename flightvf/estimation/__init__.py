"""Obstacle estimation: measurements of obstacle points and poses in, points and velocities out.

``ObstacleTracker`` (``tracker``) is the facade (docs/ARCHITECTURE.md §5). Under it:
``models`` (CV/CA kinematics, white-noise Q, steady-state error bounds),
``point_tracks`` (one filterpy KalmanFilter per point), ``batch`` (vectorised
clouds of point tracks), ``rigid_body`` and ``rotations`` (pose tracks with
angular velocity), ``cloud`` (anonymous range-sensor clouds: clusters, assignment,
ICP, velocities per cluster; its per-point work compiled with numba in the
``cloud_*`` modules, the previous numpy version kept as ``cloud_reference``).
numpy/scipy/filterpy/numba: no I/O.
"""

from .batch import BatchedPointTracks
from .cloud import CloudTracker, CloudTrackerConfig
from .models import KinematicModel, steady_state, steady_state_error, tune_q, velocity_error_bound
from .point_tracks import PointTrack, PointTracks
from .rigid_body import RigidBodyTrack, RotationTrack
from .tracker import (
    REASONS,
    ObstacleEstimate,
    ObstacleTracker,
    Rejection,
    TrackerConfig,
    UpdateReport,
)

__all__ = [
    "REASONS",
    "BatchedPointTracks",
    "CloudTracker",
    "CloudTrackerConfig",
    "KinematicModel",
    "ObstacleEstimate",
    "ObstacleTracker",
    "PointTrack",
    "PointTracks",
    "Rejection",
    "RigidBodyTrack",
    "RotationTrack",
    "TrackerConfig",
    "UpdateReport",
    "steady_state",
    "steady_state_error",
    "tune_q",
    "velocity_error_bound",
]
