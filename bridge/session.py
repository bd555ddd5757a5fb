"""What one run of the commander is made of: its options, its vehicles, its exit codes."""

from __future__ import annotations

import math
from dataclasses import dataclass

from bridge.action import Action
from bridge.connection import Link, VehicleIdentity
from bridge.mission import VehicleSpec
from bridge.obstacles import CloudObstacles, MavlinkObstacles, NoObstacles, StaticObstacles
from bridge.offboard import Offboard
from bridge.telemetry import Telemetry
from flightvf.busy_poll import DEFAULT_BOUND_S

# Where the obstacle points of a tick come from (``estimate(t) -> (points, velocities, age)``).
ObstacleSource = MavlinkObstacles | CloudObstacles | StaticObstacles | NoObstacles

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_USAGE = 2  # bad command line or mission file
EXIT_LINK = 3  # no vehicle, or the link was lost
EXIT_REFUSED = 4  # the vehicle refused a step (arm, mode, takeoff)
EXIT_LANDING = 5  # landing was commanded but not confirmed


class Interrupted(Exception):
    """SIGINT/SIGTERM while a step was waiting."""


@dataclass
class Options:
    """Command-line settings of one run."""

    connect: str = "udpin:0.0.0.0:14540"
    autopilot: str | None = None  # override the heartbeat's flavour
    rate: float = 50.0
    signing_key: bytes | None = None
    allow_unsigned: bool = False
    log_dir: str | None = None
    quiet: bool = False
    # Poll the links without blocking for up to busy_poll_bound wall s after a setpoint
    # before blocking in select (flightvf.busy_poll): "auto" | "on" | "off".
    busy_poll: str = "auto"
    busy_poll_bound: float = DEFAULT_BOUND_S


@dataclass
class VehicleSession:
    """Everything about one vehicle on one link."""

    spec: VehicleSpec
    link: Link
    ident: VehicleIdentity | None = None
    tel: Telemetry | None = None
    action: Action | None = None
    offboard: Offboard | None = None
    streaming: bool = False
    last_stream_t: float = -math.inf
    last_stream_seen: float = -math.inf  # the vehicle's newest stamp at the last hold
    last_stream_wall: float = -math.inf
    ground_z: float = 0.0
    yaw: float = 0.0
    airborne: bool = False
    reentries: int = 0  # OFFBOARD re-engagements after a failsafe hold
    pilot: bool = False  # a pilot took over: we do not land it

    @property
    def name(self) -> str:
        sysid = self.ident.system_id if self.ident is not None else self.spec.system_id
        return f"vehicle {sysid}"
