"""pymavlink set up once for the bridge: MAVLink 2, the ardupilotmega dialect."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set before the import)

mavutil.set_dialect("ardupilotmega")
mavlink = mavutil.mavlink


class LinkError(RuntimeError):
    """The link could not be opened, or the vehicle did not answer in time."""


__all__ = ["LinkError", "mavlink", "mavutil"]
