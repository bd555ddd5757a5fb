"""The endpoint in process, on a real sim.World: random well-formed messages never raise."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flightvf.frames import enu_to_ned
from sim.sitl import px4_modes as px4
from sim.sitl import telemetry as tm
from sim.sitl.ardupilot import MODE_NAMES, ArduPilotEndpoint
from sim.sitl.link import Received, UdpLink
from sim.sitl.setpoints import MASK_POSITION, MASK_VELOCITY, MASK_VELOCITY_YAW
from sim.sitl.vehicle_endpoint import VehicleEndpoint
from sim.world import World

TYPES = [
    mavlink.MAVLink_command_long_message,
    mavlink.MAVLink_command_int_message,
    mavlink.MAVLink_set_position_target_local_ned_message,
    mavlink.MAVLink_set_mode_message,
    mavlink.MAVLink_param_request_list_message,
    mavlink.MAVLink_param_request_read_message,
    mavlink.MAVLink_param_set_message,
    mavlink.MAVLink_mission_request_list_message,
    mavlink.MAVLink_mission_count_message,
    mavlink.MAVLink_mission_clear_all_message,
    mavlink.MAVLink_mission_request_int_message,
    mavlink.MAVLink_timesync_message,
    mavlink.MAVLink_heartbeat_message,
    # Added with the mission protocol, FTP and PX4's parameter answers.
    mavlink.MAVLink_mission_item_int_message,
    mavlink.MAVLink_mission_item_message,
    mavlink.MAVLink_mission_ack_message,
    mavlink.MAVLink_mission_set_current_message,
    mavlink.MAVLink_file_transfer_protocol_message,
]
COMMANDS = [400, 22, 21, 20, 176, 17, 192, 511, 510, 512, 520, 410, 0, 31337, 65535, 300, 224, 519]
INT_RANGES = {
    "uint8_t": (0, 255),
    "int8_t": (-128, 127),
    "uint16_t": (0, 65535),
    "int16_t": (-32768, 32767),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
}


def _float(rng: random.Random) -> float:
    return rng.choice(
        [
            math.nan,
            math.inf,
            -math.inf,
            0.0,
            1.0,
            21196.0,
            1e38,
            rng.uniform(-10, 10),
            rng.uniform(-1e6, 1e6),
        ]
    )


def _random_message(rng: random.Random, cls, sysid: int):
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    args = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
        n = lengths.get(name, 0)
        if name == "target_system":
            args.append(rng.choice([sysid, sysid, sysid, 0, 7]))
        elif name == "target_component":
            args.append(rng.choice([1, 1, 1, 0, 77]))
        elif name == "command":
            args.append(rng.choice(COMMANDS))
        elif name == "coordinate_frame":
            args.append(rng.choice([1, 1, 8, 7, 9, 0, 255]))
        elif name == "type_mask":
            args.append(
                rng.choice(
                    [
                        MASK_VELOCITY,
                        MASK_POSITION,
                        MASK_VELOCITY_YAW,
                        0,
                        0xFFFF,
                        rng.randrange(65536),
                    ]
                )
            )
        elif ftype == "char":
            args.append(
                rng.choice(
                    [
                        b"MIS_TAKEOFF_ALT",
                        b"COM_OBL_RC_ACT",
                        b"GUID_TIMEOUT",
                        b"_HASH_CHECK",
                        rng.randbytes(rng.randrange(0, n + 1)),
                    ]
                )
            )
        elif ftype in ("float", "double"):
            args.append([_float(rng) for _ in range(n)] if n else _float(rng))
        else:
            lo, hi = INT_RANGES[ftype]
            vals = [rng.choice([lo, hi, 0, 1, rng.randint(lo, hi)]) for _ in range(max(n, 1))]
            args.append(vals if n else vals[0])
    return cls(*args)


class _Sink:
    data = b""

    def write(self, b):
        self.data = bytes(b)


@pytest.mark.parametrize("cls", [VehicleEndpoint, ArduPilotEndpoint])
def test_random_well_formed_messages_never_raise(cls):
    rng = random.Random(7)
    world = World(None, n_vehicles=1)
    link = UdpLink("api0", ("127.0.0.1", 0), None)
    ep = cls(world.vehicles[0], index=0, sysid=1, links=[link], rates=[tm.ONBOARD_RATES])
    sink = _Sink()
    enc = mavlink.MAVLink(sink, srcSystem=255, srcComponent=190)
    addr = ("127.0.0.1", 9)  # discard port: replies go nowhere
    try:
        for k in range(4200):  # 18 message types: every handler still gets its share
            msg = _random_message(rng, rng.choice(TYPES), 1)
            enc.send(msg)  # through a real frame, as from the wire
            for rx in link.decode_datagram(sink.data, addr):
                ep.handle(Received(rx.msg, addr, link, False), world.t)
                ep.flush_pending()
            if k % 10 == 0:
                world.step(4)
                ep.update(world.t)
                ep.stream(world.t)
            hb = ep.heartbeat()
            if cls is VehicleEndpoint:
                assert px4.lookup(*px4.unpack_custom_mode(hb.custom_mode)) is not None
            else:
                assert hb.custom_mode in MODE_NAMES
        assert ep.stats.command_errors == 0
        # Every handler was exercised, and nothing raised.
        assert ep.stats.commands >= 250 and ep.stats.setpoints >= 100
        assert ep.stats.rejected_setpoints >= 50 and ep.stats.wrong_target >= 100
    finally:
        link.close()
        world.close()


@pytest.mark.parametrize("proof, expected", [(1.0, 1), (0.0, 0)])  # TEMPORARILY_REJECTED, OK
def test_offboard_proof_time(proof, expected):
    world = World(None, n_vehicles=1)
    link = UdpLink("api0", ("127.0.0.1", 0), None)
    try:
        ep = VehicleEndpoint(
            world.vehicles[0],
            index=0,
            sysid=1,
            links=[link],
            rates=[tm.ONBOARD_RATES],
            offboard_proof_time=proof,
        )
        sink = _Sink()
        enc = mavlink.MAVLink(sink, srcSystem=255, srcComponent=190)
        enc.send(
            mavlink.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, 1, MASK_VELOCITY, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
            )
        )
        world.step(240)  # t = 1 s
        (rx,) = link.decode_datagram(sink.data, ("127.0.0.1", 9))
        assert ep.handle(rx, world.t) is True  # an accepted setpoint
        world.step(12)
        ep.update(world.t)
        custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert ep.set_mode_request(custom, px4.MAIN_OFFBOARD) == expected
    finally:
        link.close()
        world.close()


def test_do_reposition_flies_to_a_geodetic_point_and_holds():
    world = World(None, n_vehicles=1)
    link = UdpLink("api0", ("127.0.0.1", 0), None)
    try:
        ep = VehicleEndpoint(
            world.vehicles[0], index=0, sysid=1, links=[link], rates=[tm.ONBOARD_RATES]
        )

        def run(seconds):
            for _ in range(int(seconds * 240)):
                world.step(1)
                ep.update(world.t)

        run(1.2)  # pre-arm checks pass after 1 s
        assert ep.arm_request() == 0
        assert ep.takeoff_request(math.nan) == 0
        run(8.0)
        assert ep.mode == px4.AUTO_LOITER
        target_ned = np.array([2.0, 1.0, -2.0])  # 2 m north, 1 m east, 2 m up
        lat, lon, alt = ep.home.geodetic(target_ned)
        sink = _Sink()
        enc = mavlink.MAVLink(sink, srcSystem=255, srcComponent=190)
        enc.send(
            mavlink.MAVLink_command_int_message(
                1,
                1,
                mavlink.MAV_FRAME_GLOBAL,
                mavlink.MAV_CMD_DO_REPOSITION,
                0,
                0,
                -1,
                1,
                0,
                math.nan,
                int(round(lat * 1e7)),
                int(round(lon * 1e7)),
                alt,
            )
        )
        (rx,) = link.decode_datagram(sink.data, ("127.0.0.1", 9))
        ep.handle(rx, world.t)
        assert ep.stats.command_errors == 0
        run(10.0)
        pos = enu_to_ned(world.vehicles[0].true_state.pos)
        np.testing.assert_allclose(pos, target_ned, atol=0.15)
        assert ep.mode == px4.AUTO_LOITER
        # Underground or absurd targets are refused; NaN keeps the coordinate.
        assert ep.reposition_request(lat, lon, ep.home.alt - 5.0, math.nan) == 2  # DENIED
        assert ep.reposition_request(math.inf, lon, alt, math.nan) == 2
        assert ep.reposition_request(math.nan, math.nan, math.nan, 90.0) == 0
    finally:
        link.close()
        world.close()


def test_state_telemetry_is_stamped_with_the_estimate_sample_time():
    """PX4 stamps LOCAL_POSITION_NED, ATTITUDE, ATTITUDE_QUATERNION, ... with the uORB
    sample's timestamp (``lpos.timestamp``, ``att.timestamp`` in its mavlink streams),
    not the send time; SYSTEM_TIME says the vehicle's clock now. The estimator samples at
    50 Hz (every 5 physics steps) and a lockstep tick ends anywhere between two samples:
    stamped with the send time, a state up to 20.8 ms old looked fresh, and a lidar scan
    was put in the world with the attitude of a moment before its own time. Over
    loopback: the endpoint's datagrams read by pymavlink's parser."""
    import socket

    world = World(None, n_vehicles=1)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    link = UdpLink("api0", ("127.0.0.1", 0), rx.getsockname())
    try:
        ep = VehicleEndpoint(
            world.vehicles[0], index=0, sysid=1, links=[link], rates=[tm.ONBOARD_RATES]
        )
        world.step(7)  # two steps after the sample of step 5
        ep.update(world.t)
        link.begin_bundle()
        ep.stream(world.t)
        link.flush_bundle()
        est = world.vehicles[0].estimated_state()
        assert est.t < world.t - 1e-3, (est.t, world.t)
        parser = mavlink.MAVLink(None)
        got = {}
        while len(got) < len(tm.ONBOARD_RATES) - 3:
            data = rx.recv(65535)
            for m in parser.parse_buffer(data) or []:
                got[m.get_type()] = m
        sample_ms, now_ms = int(est.t * 1000.0 + 1e-6), int(world.t * 1000.0 + 1e-6)
        assert sample_ms != now_ms
        for name in ("LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION",
                     "GLOBAL_POSITION_INT"):  # fmt: skip
            assert got[name].time_boot_ms == sample_ms, (name, got[name].time_boot_ms)
        for name in ("ALTITUDE", "GPS_RAW_INT"):
            assert got[name].time_usec == int(est.t * 1e6 + 1e-3), name
        assert got["SYSTEM_TIME"].time_boot_ms == now_ms
    finally:
        link.close()
        rx.close()
        world.close()


def _offboard_flight(quiet: bool) -> list:
    """Take off, fly OFFBOARD on setpoints every 10 steps (a lockstep tick), descend into
    the ground (landed in OFFBOARD, PX4's auto-disarm), arm and fly again, then let the
    stream stop (offboard-loss failsafe, its action): per step what the mode logic set."""
    world = World(None, n_vehicles=1)
    link = UdpLink("api0", ("127.0.0.1", 0), None)
    seen: list = []
    try:
        ep = VehicleEndpoint(
            world.vehicles[0], index=0, sysid=1, links=[link], rates=[tm.ONBOARD_RATES]
        )
        ep._quiet_offboard = quiet

        def setpoint(v_ned) -> None:
            msg = mavlink.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, 1, MASK_VELOCITY, 0, 0, 0, *v_ned, 0, 0, 0, 0, 0
            )
            assert ep._on_setpoint(msg, world.t)

        def run(ticks: int, v_ned=None) -> None:
            for _ in range(ticks):
                if v_ned is not None:
                    setpoint(v_ned)
                for _ in range(10):
                    world.step(1)
                    ep.update(world.t)
                    seen.append((world.t, ep.t, ep.mode.name, ep.armed, ep.failsafe,
                                 ep.landed_since, ep.has_taken_off,
                                 ep.failsafe_t0 if ep.failsafe else None))  # fmt: skip

        run(30)  # pre-arm checks
        custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        for _ in range(2):
            assert ep.arm_request() == 0 and ep.takeoff_request(math.nan) == 0
            run(200)
            assert ep.mode == px4.AUTO_LOITER
            run(30, (0.0, 0.0, 0.0))  # the proof-of-life stream
            assert ep.set_mode_request(custom, px4.MAIN_OFFBOARD) == 0
            run(40, (0.5, -0.3, 0.1))
            run(160, (0.0, 0.0, 1.0))  # down into the ground, still in OFFBOARD
            assert not ep.armed and any(s[5] is not None for s in seen)
        assert ep.arm_request() == 0 and ep.takeoff_request(math.nan) == 0
        run(200)
        run(30, (0.0, 0.0, 0.0))
        assert ep.set_mode_request(custom, px4.MAIN_OFFBOARD) == 0
        run(20, (0.3, 0.0, 0.0))
        run(250)  # the stream stops: failsafe, then its action
        assert any(s[4] == "offboard_loss" for s in seen)
        seen.append(tuple(world.vehicles[0].true_state.pos.tolist()))
        return seen
    finally:
        link.close()
        world.close()


def test_quiet_offboard_steps_keep_the_mode_logic_of_every_step():
    """``VehicleEndpoint.update`` skips the mode logic of a physics step in which it can
    do nothing (armed in OFFBOARD, airborne, no failsafe, the stream fresh): each change
    (landing in OFFBOARD, auto-disarm, offboard loss, its action) in the same step as the
    full logic of every step."""
    assert _offboard_flight(quiet=True) == _offboard_flight(quiet=False)


def test_a_setpoint_repeated_for_a_state_already_stepped_on_is_not_a_tick():
    """A lockstep world steps once per setpoint that ticks it. The commander stamps each
    setpoint with the vehicle time of the state it answers (SYSTEM_TIME's time_boot_ms)
    and sends it again after STILL_RESEND_S when no newer state came: if the world had
    stepped on the first, stepping on the resend too put it a tick ahead of the
    commander (a missed tick). Flown, counted, and not a tick. 0 names no state (the
    tests' clients send it): every such setpoint ticks, as before."""
    world = World(None, n_vehicles=1)
    link = UdpLink("api0", ("127.0.0.1", 0), None)
    try:
        ep = VehicleEndpoint(
            world.vehicles[0], index=0, sysid=1, links=[link], rates=[tm.ONBOARD_RATES]
        )
        sink = _Sink()
        enc = mavlink.MAVLink(sink, srcSystem=255, srcComponent=190)

        def setpoint(stamp_ms: int, vn: float = 0.0) -> bool:
            enc.send(
                mavlink.MAVLink_set_position_target_local_ned_message(
                    stamp_ms, 1, 1, 1, MASK_VELOCITY, 0, 0, 0, vn, 0, 0, 0, 0, 0, 0, 0
                )
            )
            (rx,) = link.decode_datagram(sink.data, ("127.0.0.1", 9))
            return ep.handle(rx, world.t)

        def step() -> int:
            """One lockstep tick: the steps, then the state out (SYSTEM_TIME's stamp)."""
            world.step(10)
            ep.update(world.t)
            ep.stream(world.t)
            return ep.build("SYSTEM_TIME", link).time_boot_ms

        state = step()
        assert state > 0
        assert setpoint(state) is True  # the answer to this state: a tick
        assert setpoint(state) is True  # again before the world stepped: the same tick
        newer = step()
        assert setpoint(state, vn=0.5) is False  # a resend for a state stepped on
        assert ep.stats.repeated_setpoints == 1 and ep.stats.setpoints == 3
        assert ep.last_setpoint.vector[1] == 0.5  # flown (PX4 flies every setpoint)
        assert setpoint(newer) is True
        assert setpoint(0) is True and setpoint(0) is True  # no state named
        step()
        assert setpoint(0) is True
        assert setpoint(newer + 1) is True  # another clock's stamp: not a repeat
        assert ep.stats.repeated_setpoints == 1
    finally:
        link.close()
        world.close()


@pytest.mark.parametrize("airframe", ["cf2x", "generic_quad"])
@pytest.mark.parametrize("cls", [VehicleEndpoint, ArduPilotEndpoint])
def test_takeoff_holds_the_altitude_asked_not_where_it_was_judged_reached(cls, airframe):
    """PX4 (navigator/takeoff.cpp, rotary wing) loiters at the takeoff *setpoint* once the
    climb is within the acceptance radius; ArduCopter holds its takeoff target. The
    simulator held where the vehicle was when judged reached (0.1 m short): it settled at
    0.889 m for a 1 m takeoff, under the commander's 90 % wait, and a lossy flight whose
    telemetry missed the overshoot's peak never saw the climb done (CI, 1788d5c). The
    altitude is above home, where the vehicle stood (param 7 AMSL on PX4), not above
    the ground its body rests over (generic_quad: 0.05 m below home)."""
    world = World(None, n_vehicles=1, airframe=airframe)
    link = UdpLink("api0", ("127.0.0.1", 0), None)
    try:
        ep = cls(world.vehicles[0], index=0, sysid=1, links=[link], rates=[tm.ONBOARD_RATES])

        def run(seconds):
            for _ in range(int(seconds * 240)):
                world.step(1)
                ep.update(world.t)

        run(1.2)  # pre-arm checks pass after 1 s
        z0 = float(world.vehicles[0].true_state.pos[2])
        if cls is ArduPilotEndpoint:
            guided = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            assert ep.set_mode_request(guided, 4) == 0  # GUIDED
            assert ep.arm_request() == 0
            assert ep.takeoff_request(1.0) == 0  # ArduPilot: metres above home
        else:
            assert ep.arm_request() == 0
            assert ep.takeoff_request(ep.home.alt + ep.home_enu[2] + 1.0) == 0  # AMSL
        run(12.0)
        assert not ep.is_taking_off()
        climbed = float(world.vehicles[0].true_state.pos[2]) - z0
        assert abs(climbed - 1.0) <= 0.02, climbed
    finally:
        link.close()
        world.close()


def test_exit_stats_report_link_send_errors():
    """A send the OS refuses (here: port 0) is counted by the link and said at exit."""
    from sim.sitl.runtime import Pacing, SitlRuntime

    world = World(None, n_vehicles=1)
    link = UdpLink("api0", ("127.0.0.1", 0), None)
    try:
        ep = VehicleEndpoint(
            world.vehicles[0], index=0, sysid=1, links=[link], rates=[tm.ONBOARD_RATES]
        )
        rt = SitlRuntime(world, [ep], [], Pacing())
        link.send(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3), 1, 1, ("127.0.0.1", 0))
        assert rt.stats()["vehicles"][0]["links"]["api0"]["send_errors"] == 1
    finally:
        link.close()
        world.close()
