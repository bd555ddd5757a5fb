"""The mission protocol (PX4's mavlink_mission.cpp) and AUTO.MISSION, in process.

Protocol tests drive ``MissionResponder`` with messages as a ground station sends
them; the flight test runs the endpoint on a real ``sim.World``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flightvf.frames import enu_to_ned
from sim.sitl import mission as mi
from sim.sitl import px4_modes as px4
from sim.sitl import telemetry as tm
from sim.sitl.link import UdpLink
from sim.sitl.mission import MissionResponder
from sim.sitl.vehicle_endpoint import VehicleEndpoint

GCS = (255, 190)
REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
HOME = tm.Home()


def _from(msg, src=GCS):
    msg._header = mavlink.MAVLink_header(msg.id, srcSystem=src[0], srcComponent=src[1])
    return msg


def _item(seq, cmd=mavlink.MAV_CMD_NAV_WAYPOINT, ned=(0.0, 0.0, -1.0), frame=REL, p1=0.0):
    lat, lon, _ = HOME.geodetic(np.array(ned))
    return _from(
        mavlink.MAVLink_mission_item_int_message(
            1,
            1,
            seq,
            frame,
            cmd,
            0,
            1,
            p1,
            0.0,
            0.0,
            math.nan,
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            -ned[2],
        )
    )


def _upload(m: MissionResponder, items, now=0.0) -> list:
    """A ground station's upload; returns every reply in order."""
    out = m.handle(_from(mavlink.MAVLink_mission_count_message(1, 1, len(items), 0)), now)
    replies = list(out)
    for it in items:
        assert out and out[-1].get_type() == "MISSION_REQUEST_INT", out
        assert out[-1].seq == it.seq and out[-1].target_system == GCS[0]
        out = m.handle(it, now)
        replies += out
    return replies


def test_upload_then_download_round_trip():
    m = MissionResponder()
    items = [
        _item(0, mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, -1.0)),
        _item(1, ned=(2.0, 0.0, -1.0)),
        _item(2, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=mavlink.MAV_FRAME_MISSION),
    ]
    replies = _upload(m, items)
    assert replies[-1].get_type() == "MISSION_ACK"
    assert replies[-1].type == mavlink.MAV_MISSION_ACCEPTED
    assert len(m.store.mission) == 3
    (count,) = m.handle(_from(mavlink.MAVLink_mission_request_list_message(1, 1, 0)), 0.0)
    assert count.get_type() == "MISSION_COUNT" and count.count == 3
    got = []
    for seq in range(3):
        (reply,) = m.handle(_from(mavlink.MAVLink_mission_request_int_message(1, 1, seq, 0)), 0.0)
        assert reply.get_type() == "MISSION_ITEM_INT" and reply.seq == seq
        got.append(reply)
    assert [g.command for g in got] == [it.command for it in items]
    assert [(g.x, g.y, g.z) for g in got] == [(it.x, it.y, it.z) for it in items]
    assert got[0].current == 1 and got[1].current == 0
    # The same request again is answered again (a lost reply); a jump aborts.
    (again,) = m.handle(_from(mavlink.MAVLink_mission_request_int_message(1, 1, 2, 0)), 0.0)
    assert again.seq == 2
    assert m.handle(_from(mavlink.MAVLink_mission_ack_message(1, 1, 0, 0)), 0.0) == []
    assert m.transfer is None
    # The float variant (MISSION_REQUEST) gets MISSION_ITEM in degrees.
    m.handle(_from(mavlink.MAVLink_mission_request_list_message(1, 1, 0)), 0.0)
    (f,) = m.handle(_from(mavlink.MAVLink_mission_request_message(1, 1, 0, 0)), 0.0)
    assert f.get_type() == "MISSION_ITEM" and f.x == pytest.approx(items[0].x / 1e7)
    # Out of order (PX4: "Req. WP was unexpected"): MAV_MISSION_ERROR, transfer over.
    req = mavlink.MAVLink_mission_request_int_message(1, 1, 2, 0)
    (ack,) = m.handle(_from(req), 0.0)
    assert ack.get_type() == "MISSION_ACK" and ack.type == mavlink.MAV_MISSION_ERROR
    assert m.transfer is None


def test_partial_failure_keeps_the_old_mission():
    m = MissionResponder()
    _upload(m, [_item(0), _item(1, ned=(1.0, 0, -1))])
    old = list(m.store.mission)
    m.handle(_from(mavlink.MAVLink_mission_count_message(1, 1, 3, 0)), 0.0)
    m.handle(_item(0, ned=(5.0, 0, -1)), 0.0)
    bad = _item(1, cmd=31337)
    (ack,) = m.handle(bad, 0.0)
    assert ack.get_type() == "MISSION_ACK" and ack.type == mavlink.MAV_MISSION_UNSUPPORTED
    assert m.store.mission == old and m.transfer is None
    # An unsupported frame, a non-finite altitude, a sequence jump: each its own error.
    for item, code in (
        (_item(0, frame=mavlink.MAV_FRAME_LOCAL_NED), mavlink.MAV_MISSION_UNSUPPORTED_FRAME),
        (_item(0, ned=(0, 0, math.nan)), mavlink.MAV_MISSION_INVALID_PARAM7),
        (_item(1), mavlink.MAV_MISSION_INVALID_SEQUENCE),
    ):
        m.handle(_from(mavlink.MAVLink_mission_count_message(1, 1, 2, 0)), 0.0)
        (ack,) = m.handle(item, 0.0)
        assert ack.type == code, (item, ack)
        assert m.store.mission == old
    # Too many items: NO_SPACE at once. Count 0 clears.
    (ack,) = m.handle(_from(mavlink.MAVLink_mission_count_message(1, 1, 60000, 0)), 0.0)
    assert ack.type == mavlink.MAV_MISSION_NO_SPACE
    (ack,) = m.handle(_from(mavlink.MAVLink_mission_count_message(1, 1, 0, 0)), 0.0)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and m.store.mission == []


def test_retries_and_timeout():
    m = MissionResponder()
    m.handle(_from(mavlink.MAVLink_mission_count_message(1, 1, 2, 0)), 0.0, "peer")
    assert m.poll(0.1) == []
    ((req, addr),) = m.poll(0.3)  # no item for 250 ms: ask again
    assert req.get_type() == "MISSION_REQUEST_INT" and req.seq == 0 and addr == "peer"
    m.handle(_item(0), 0.4)
    ((req, _),) = m.poll(0.7)
    assert req.seq == 1
    assert m.poll(6.0) == [] and m.transfer is None  # 5 s silent: abandoned
    assert m.stats["timeouts"] == 1 and m.store.mission == []
    assert any("timeout" in text for _, text in m.notices)
    # A second partner cannot start an upload while one runs; clear-all is ACKed.
    m.handle(_from(mavlink.MAVLink_mission_count_message(1, 1, 2, 0)), 10.0)
    (ack,) = m.handle(_from(mavlink.MAVLink_mission_count_message(1, 1, 2, 0), (254, 1)), 10.0)
    assert ack.type == mavlink.MAV_MISSION_ERROR and ack.target_system == 254
    (ack,) = m.handle(_from(mavlink.MAVLink_mission_clear_all_message(1, 1, 0)), 10.0)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED


class _Sink:
    def __init__(self):
        self.data = b""

    def write(self, b):
        self.data += b


def test_auto_mission_flies_takeoff_waypoints_and_land():
    from sim.world import World  # noqa: PLC0415

    world = World(None, n_vehicles=1)
    link = UdpLink("api0", ("127.0.0.1", 0), None)
    try:
        ep = VehicleEndpoint(
            world.vehicles[0], index=0, sysid=1, links=[link], rates=[tm.ONBOARD_RATES]
        )
        reached: list[int] = []
        sent = ep.broadcast

        def spy(msg):
            if msg.get_type() == "MISSION_ITEM_REACHED":
                reached.append(msg.seq)
            sent(msg)

        ep.broadcast = spy
        items = [
            _item(0, mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, -1.0)),
            _item(1, ned=(1.5, 0.0, -1.0)),
            _item(2, ned=(1.5, 1.0, -1.5), p1=0.5),
            _item(3, mavlink.MAV_CMD_DO_CHANGE_SPEED, frame=mavlink.MAV_FRAME_MISSION),
            _item(4, mavlink.MAV_CMD_NAV_LAND, (1.5, 1.0, 0.0)),
        ]
        replies = _upload(ep.mission, items)
        assert replies[-1].type == mavlink.MAV_MISSION_ACCEPTED

        def run(seconds, until=None):
            for _ in range(int(seconds * 240)):
                world.step(1)
                ep.update(world.t)
                if until is not None and until():
                    return True
            return False

        run(1.2)
        custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert ep.set_mode_request(custom, px4.MAIN_AUTO, px4.SUB_AUTO_MISSION) == 0
        assert ep.arm_request() == 0
        assert ep.mode == px4.AUTO_MISSION
        best = [math.inf]

        def near_wp2():
            p = enu_to_ned(world.vehicles[0].true_state.pos)
            best[0] = min(best[0], float(np.linalg.norm(p - np.array([1.5, 1.0, -1.5]))))
            return not ep.armed

        assert run(40.0, near_wp2), f"mission did not end: {ep.describe()}"
        assert best[0] < 0.6
        assert reached == [0, 1, 2, 3, 4]
        pos = enu_to_ned(world.vehicles[0].true_state.pos)
        assert abs(pos[0] - 1.5) < 0.4 and abs(pos[1] - 1.0) < 0.4 and pos[2] > -0.15
        cur = ep.mission_current_message()
        assert cur.seq == 4 and cur.total == 5
        assert ep.mode == px4.AUTO_LOITER
        # With no mission AUTO.MISSION is refused, as PX4 refuses an invalid mission.
        ep.mission.handle(_from(mavlink.MAVLink_mission_clear_all_message(1, 1, 0)), 0.0)
        assert ep.set_mode_request(custom, px4.MAIN_AUTO, px4.SUB_AUTO_MISSION) == 1
        assert ep.mission_current_message().mission_state == 1  # MISSION_STATE_NO_MISSION
    finally:
        link.close()
        world.close()


def test_item_validation_table():
    ok = mi.MissionItem(
        0, REL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, (0, 0, 0, 0), 473977420, 85455940, 5.0
    )
    assert mi.item_error(ok) is None
    from dataclasses import replace  # noqa: PLC0415

    assert mi.item_error(replace(ok, x=91 * 10**7)) == mavlink.MAV_MISSION_INVALID_PARAM5_X
    assert (
        mi.item_error(replace(ok, params=(math.inf, 0, 0, 0))) == mavlink.MAV_MISSION_INVALID_PARAM1
    )


def test_random_mission_traffic_never_raises_and_only_a_full_upload_replaces():
    """Hostile or confused clients: random mission messages from two partners, with
    random sequence numbers, types and times. Nothing raises; the stored mission
    changes only at an ACCEPTED ack (or a clear), never to a partial list."""
    import random  # noqa: PLC0415

    rng = random.Random(3)
    m = MissionResponder()
    now = 0.0
    for _ in range(4000):
        now += rng.choice([0.0, 0.01, 0.3, 6.0])
        src = rng.choice([GCS, GCS, (254, 1)])
        mtype = rng.choice([0, 0, 0, 1, 2, 7])
        kind = rng.randrange(7)
        if kind == 0:
            msg = mavlink.MAVLink_mission_count_message(1, 1, rng.choice([0, 1, 3, 600]), mtype)
        elif kind == 1:
            msg = _item(rng.randrange(4), rng.choice([16, 20, 21, 22, 178, 999]))
            msg.mission_type = mtype
        elif kind == 2:
            msg = mavlink.MAVLink_mission_request_int_message(1, 1, rng.randrange(5), mtype)
        elif kind == 3:
            msg = mavlink.MAVLink_mission_request_list_message(1, 1, mtype)
        elif kind == 4:
            msg = mavlink.MAVLink_mission_ack_message(1, 1, rng.choice([0, 1, 15]), mtype)
        elif kind == 5:
            msg = mavlink.MAVLink_mission_clear_all_message(1, 1, rng.choice([0, 255, 9]))
        else:
            msg = mavlink.MAVLink_mission_set_current_message(1, 1, rng.randrange(6))
        before = {t: list(v) for t, v in m.store.lists.items()}
        replies = m.handle(_from(msg, src), now, "peer")
        m.poll(now)
        for t, items in m.store.lists.items():
            if items != before[t] and items:
                # A new non-empty list: only with an ACCEPTED ack, and numbered 0..n-1.
                assert any(
                    r.get_type() == "MISSION_ACK" and r.type == mavlink.MAV_MISSION_ACCEPTED
                    for r in replies
                )
                assert [it.seq for it in items] == list(range(len(items)))
        for r in replies:
            assert r.target_system == src[0] and r.target_component == src[1]
    assert m.stats["uploads"] >= 1 and m.stats["aborted"] >= 3  # both paths were taken
