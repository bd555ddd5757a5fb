"""Connect: open each link, wait for its autopilot, attach the plugins, ask for streams."""

from __future__ import annotations

from bridge.action import Action
from bridge.connection import Link, LinkError, wait_heartbeat
from bridge.obstacles import CloudObstacles, MavlinkObstacles
from bridge.offboard import Offboard
from bridge.runtime import Runtime
from bridge.session import ObstacleSource, VehicleSession
from bridge.streams import request_home, request_rates
from bridge.telemetry import Telemetry


def connect(rt: Runtime, obstacles: ObstacleSource) -> None:
    """One session per mission vehicle, each with an identified autopilot; raises LinkError."""
    m, o = rt.m, rt.o
    for spec in m.vehicles:
        conn = spec.connect or o.connect
        if len(m.vehicles) > 1 and spec.connect is None:
            raise LinkError(f"vehicles with several entries need a connect string each ({conn})")
        link = Link(
            conn,
            key=o.signing_key,
            allow_unsigned=o.allow_unsigned,
            tlog_path=rt.log.tlog_path(spec.system_id),
        )
        s = VehicleSession(spec=spec, link=link)
        rt.sessions.append(s)
        if isinstance(obstacles, (MavlinkObstacles, CloudObstacles)):
            obstacles.attach(link, spec.origin)
    for s in rt.sessions:
        rt.say(f"{s.name}: waiting for a heartbeat on {s.link.connect}")
        s.ident = wait_heartbeat(
            s.link,
            m.heartbeat_timeout,
            system_id=None if s.spec.any_system else s.spec.system_id,
            flavour=o.autopilot,
            keepalive=rt.check_stop,
        )
        s.tel = Telemetry(s.link, s.ident.system_id, s.ident.flavour)
        s.tel.on_statustext = lambda sysid, _sev, text: rt.say(f"vehicle {sysid} says: {text}")
        s.action = Action(s.link, s.tel, rt.spin, rt.say)
        s.offboard = Offboard(s.link, s.ident.system_id, 1, m.max_speed)
        rt.say(
            f"{s.name}: {s.ident.flavour.upper()} autopilot, system {s.ident.system_id}"
            + (" (flavour forced)" if o.autopilot else "")
        )
        request_rates(
            s.link,
            s.ident.system_id,
            position=max(o.rate, 50.0),
            attitude=20.0,
            landed_state=5.0,
            health=2.0,
            global_position=5.0,
        )
        request_home(s.link, s.ident.system_id)
        if isinstance(obstacles, MavlinkObstacles):
            obstacles.request_streams(s.link)
