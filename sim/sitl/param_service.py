"""The parameter protocol on the wire, as PX4's ``mavlink_parameters.cpp`` answers it.

- PARAM_REQUEST_LIST: every PARAM_VALUE, to the sender.
- PARAM_REQUEST_READ by name or index; the name ``_HASH_CHECK`` is answered with the
  list's hash (UINT32, index -1), as PX4 does for QGroundControl's parameter cache.
- PARAM_SET: the new (or, refused, the unchanged) value on every link, as PX4
  broadcasts it; PARAM_SET of ``_HASH_CHECK`` is taken silently (PX4: "stop sending").
- An unknown name or index: PARAM_ERROR MAV_PARAM_ERROR_DOES_NOT_EXIST to the sender
  (current PX4) instead of silence, so a client need not wait for its timeout.
"""

from __future__ import annotations

import logging

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.sitl.link import Received
from sim.sitl.params import HASH_PARAM, ParamError

log = logging.getLogger("sim.sitl.vehicle_endpoint")

MAV_PARAM_ERROR_DOES_NOT_EXIST = 1


def param_name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).rstrip("\x00")


class ParamService:
    """PARAM_* messages of one endpoint (``ep``: its params, links, send, statustext)."""

    def __init__(self, ep) -> None:
        self.ep = ep
        self.errors_sent = 0

    def _error(self, rx: Received, name: str, index: int) -> None:
        self.errors_sent += 1
        src = (rx.msg.get_srcSystem(), rx.msg.get_srcComponent())
        msg = mavlink.MAVLink_param_error_message(
            src[0],
            src[1],
            name.encode("ascii", errors="replace")[:16],
            index,
            MAV_PARAM_ERROR_DOES_NOT_EXIST,
        )
        self.ep.send(rx.link, msg, rx.addr)

    def handle(self, rx: Received) -> None:
        ep, msg, link = self.ep, rx.msg, rx.link
        params = ep.params
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            for name in params.names():
                ep.send(link, params.value_message(name), rx.addr)
        elif kind == "PARAM_REQUEST_READ":
            name = param_name(msg.param_id)
            if msg.param_index < 0 and name == HASH_PARAM:
                ep.send(link, params.hash_message(), rx.addr)
                return
            try:
                if msg.param_index >= 0:
                    name = params.name_at(msg.param_index)
                ep.send(link, params.value_message(name), rx.addr)
            except ParamError as exc:
                log.info("vehicle %d: PARAM_REQUEST_READ: %s", ep.index, exc)
                self._error(rx, "" if msg.param_index >= 0 else name, max(-1, msg.param_index))
        elif kind == "PARAM_SET":
            name = param_name(msg.param_id)
            if name == HASH_PARAM:
                return
            if name not in params:
                log.info("vehicle %d: PARAM_SET of unknown %r", ep.index, name)
                self._error(rx, name, -1)
                return
            try:
                params.set_wire(name, msg.param_value, msg.param_type)
            except ParamError as exc:
                ep.statustext(mavlink.MAV_SEVERITY_WARNING, f"param refused: {exc}")
            # PX4 answers a PARAM_SET with the (new or unchanged) value on all links.
            for lk in ep.links:
                ep.send(lk, params.value_message(name))
            if rx.addr not in rx.link.destinations():
                ep.send(link, params.value_message(name), rx.addr)
