"""The obstacle publisher on a real World and a real UDP link (sim/sitl/obstacle_publisher.py):
the rate point scans go out at, as a lockstep flight publishes them (once a tick)."""

from __future__ import annotations

import socket

import numpy as np
import pytest

from bridge.framing import decode_point_datagram
from sim.sitl.link import UdpLink
from sim.sitl.obstacle_publisher import ObstaclePublisher
from sim.world import World


@pytest.fixture
def rig():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    link = UdpLink("api0", ("127.0.0.1", 0), rx.getsockname())
    world = World("paper-3d-dynamic", n_vehicles=1)
    yield world, link, rx
    world.close()
    link.close()
    rx.close()


def _scan_times(rx: socket.socket) -> set[int]:
    times: set[int] = set()
    while True:
        try:
            data = rx.recv(65535)
        except BlockingIOError:
            return times
        batch = decode_point_datagram(data)
        if batch is not None:
            times.update(batch.time_boot_ms.tolist())


@pytest.mark.parametrize("tick_s, rate", [(0.04, 10.0), (1 / 60, 10.0), (0.04, 4.0)])
def test_point_scans_go_out_at_the_configured_rate(rig, tick_s, rate):
    """Judged at tick times, the rate limit of before sent a scan at the first tick after
    each period had passed from the last send: at 25 Hz ticks and 10 Hz asked, 8.3 Hz
    (a 120 ms period). The phase is kept: the mean rate is the one asked."""
    world, link, rx = rig
    pub = ObstaclePublisher(world, 0, link, point_rate=rate)
    steps = max(1, round(tick_s / world.dt))
    seconds = 10.0
    times: set[int] = set()
    for _ in range(int(seconds / (steps * world.dt))):
        world.step(steps)
        pub.publish(world.t)
        times |= _scan_times(rx)
    # every scan sent is a distinct sensor sample, stamped with its time
    assert len(times) == pytest.approx(rate * seconds, abs=1.5)
    # No burst: a late scan shortens the next interval by its lateness, no more; in any
    # second at most one scan above the rate.
    stamps = np.array(sorted(times)) * 1e-3
    in_a_second = np.searchsorted(stamps, stamps + 1.0, side="left") - np.arange(len(stamps))
    assert in_a_second.max() <= rate + 1


def _drain_types(rx: socket.socket, parser) -> list[tuple[str, int, int, object]]:
    out = []
    while True:
        try:
            data = rx.recv(65535)
        except BlockingIOError:
            return out
        for m in parser.parse_buffer(data) or []:
            out.append((m.get_type(), m.get_srcSystem(), m.get_srcComponent(), m))


@pytest.mark.parametrize("use", ["poses", "points", "both"])
def test_the_commander_says_what_it_reads_and_nothing_else_is_built(use):
    """The commander's MavlinkObstacles.request_streams over a real pymavlink link to the
    simulator's runtime (cli-built, real UDP): with ``use = "poses"`` no point scan is
    built or sent, with ``"points"`` no ODOMETRY, with ``"both"`` both; the obstacle
    system acknowledges each request, and the vehicle's state still comes every tick."""
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from bridge.obstacles import MavlinkObstacles
    from sim.sitl import cli

    cmd = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    port = cmd.port.getsockname()[1]
    argv = ["paper-3d-dynamic", "-n", "1", "--api-ports", str(port), "--no-gcs", "--lockstep"]
    rt = cli.build_runtime(cli.build_parser().parse_args(argv))
    parser = mavlink.MAVLink(None)
    pub = rt.publishers[0]
    try:
        rt._telemetry(tick=True)
        cmd.recv_match(type="HEARTBEAT", blocking=True, timeout=5)  # learns the sim's address
        link = type("L", (), {"mav": cmd.mav})()
        MavlinkObstacles(3, [], use=use).request_streams(link)
        for _ in range(50):
            rt.poll(0.01)
            if pub.commands == 2:
                break
        acks = []
        kinds: list[tuple] = []
        for _ in range(25):  # 1 vehicle s of lockstep ticks
            rt._step(10)
            rt._telemetry(tick=True)
            rt.poll(0.0)
            got = _drain_types(cmd.port, parser)
            kinds += got
            acks += [m for k, s, _c, m in got if k == "COMMAND_ACK" and s == pub.sysid]
    finally:
        rt.close()
        rt.world.close()
        cmd.close()
    assert pub.commands == 2
    assert [a.result for a in acks] == [mavlink.MAV_RESULT_ACCEPTED] * 2
    assert sum(k == "LOCAL_POSITION_NED" for k, *_ in kinds) >= 25
    points = sum(k == "OBSTACLE_DISTANCE_3D" for k, *_ in kinds)
    poses = sum(k == "ODOMETRY" for k, *_ in kinds)
    assert (points > 0) == (use != "poses"), (use, points)
    assert (poses > 0) == (use != "points"), (use, poses)
    assert (pub.sent_points > 0) == (use != "poses")
    assert (pub.sent_poses > 0) == (use != "points")


def test_commands_the_publisher_does_not_know_are_refused_not_raised(rig):
    """NaN or infinite parameters, a message id it does not send, another command:
    refused with a MAV_RESULT, the switches left as they were."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    world, link, _rx = rig
    pub = ObstaclePublisher(world, 0, link)
    interval = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    od3d, odometry = mavlink.MAVLINK_MSG_ID_OBSTACLE_DISTANCE_3D, mavlink.MAVLINK_MSG_ID_ODOMETRY
    cases = [
        (interval, float("nan"), -1.0, mavlink.MAV_RESULT_DENIED),
        (interval, float(od3d), float("inf"), mavlink.MAV_RESULT_DENIED),
        (interval, 1e30, -1.0, mavlink.MAV_RESULT_DENIED),
        (interval, float(mavlink.MAVLINK_MSG_ID_HEARTBEAT), -1.0, mavlink.MAV_RESULT_DENIED),
        (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0, mavlink.MAV_RESULT_UNSUPPORTED),
    ]
    for command, p1, p2, result in cases:
        msg = mavlink.MAVLink_command_long_message(200, 0, command, 0, p1, p2, 0, 0, 0, 0, 0)
        assert pub.command(msg) == result
    assert pub.points_wanted and pub.poses_wanted
    stop = mavlink.MAVLink_command_long_message(200, 0, interval, 0, float(od3d), -1, 0, 0, 0, 0, 0)
    assert pub.command(stop) == mavlink.MAV_RESULT_ACCEPTED and not pub.points_wanted
    every = mavlink.MAVLink_command_long_message(
        200, 0, interval, 0, float(od3d), 2e5, 0, 0, 0, 0, 0
    )
    assert pub.command(every) == mavlink.MAV_RESULT_ACCEPTED and pub.points_wanted
    assert pub.point_period == pytest.approx(0.2)
    off = mavlink.MAVLink_command_long_message(
        200, 0, interval, 0, float(odometry), -1, 0, 0, 0, 0, 0
    )
    assert pub.command(off) == mavlink.MAV_RESULT_ACCEPTED and not pub.poses_wanted
