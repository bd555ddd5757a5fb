"""SITL endpoint benchmarks: decoding, signing, achievable speed, command and lockstep latency.

Run: ``python bench/bench_sitl.py`` (about a minute). Prints medians; the figures go
into docs/results/sitl.md. Processes run on free loopback ports and are stopped.
"""

from __future__ import annotations

import random
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from flightlab.processes import SitlProcess  # noqa: E402
from sim.sitl import setpoints as S  # noqa: E402
from sim.sitl.link import UdpLink  # noqa: E402
from sim.sitl.signing import SigningPolicy, key_from_passphrase, timestamp_now  # noqa: E402


class _Sink:
    data = b""

    def write(self, b):
        self.data = bytes(b)


def _frame(msg, key=None) -> bytes:
    sink = _Sink()
    mav = mavlink.MAVLink(sink, srcSystem=255, srcComponent=190)
    if key:
        mav.signing.secret_key, mav.signing.sign_outgoing = key, True
        mav.signing.timestamp = timestamp_now()
    mav.send(msg)
    return sink.data


def median_of(fn, repeats=5):
    return statistics.median(fn() for _ in range(repeats))


def bench_decode() -> None:
    sp = mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, S.MASK_VELOCITY, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0
    )
    good = _frame(sp)
    rng = random.Random(0)
    garbage = [rng.randbytes(200) for _ in range(1000)]
    link = UdpLink("bench", ("127.0.0.1", 0), None)
    addr = ("127.0.0.1", 1)

    def run_good():
        t = time.perf_counter()
        for _ in range(5000):
            link.decode_datagram(good, addr)
        return (time.perf_counter() - t) / 5000 * 1e6

    def run_garbage():
        t = time.perf_counter()
        for g in garbage:
            link.decode_datagram(g, addr)
        return (time.perf_counter() - t) / len(garbage) * 1e6

    def run_decode_setpoint():
        msg = link.decode_datagram(good, addr)[0].msg
        pos = [0.0, 0.0, -1.0]
        t = time.perf_counter()
        for _ in range(5000):
            S.decode_local_ned(msg, position_ned=pos, yaw_ned=0.0)
        return (time.perf_counter() - t) / 5000 * 1e6

    key = key_from_passphrase("bench")
    signed = [_frame(sp, key) for _ in range(2000)]

    def run_verify():
        pol = SigningPolicy(secret_key=key)
        t = time.perf_counter()
        for f in signed:
            pol.check(f, 84)
        return (time.perf_counter() - t) / len(signed) * 1e6

    print(f"decode valid setpoint datagram      {median_of(run_good):7.1f} us")
    print(f"decode 200-byte garbage datagram    {median_of(run_garbage):7.1f} us")
    print(f"type_mask decode + NED->ENU         {median_of(run_decode_setpoint):7.1f} us")
    print(f"signature verify (SHA-256 + replay) {median_of(run_verify):7.1f} us")
    link.close()


def bench_speed(scenario, vehicles, rates, label) -> None:
    """Simulated seconds per wall second at --speed max (no client load beyond receiving)."""
    res = []
    for _ in range(3):
        with SitlProcess(
            scenario, vehicles=vehicles, speed="max", rates=rates, args=["--duration", "20"]
        ) as sitl:
            t0 = time.perf_counter()
            while sitl.proc.poll() is None and time.perf_counter() - t0 < 60:
                for c in sitl.conns:
                    while c.recv_match(blocking=False) is not None:
                        pass
                time.sleep(0.005)
            wall = time.perf_counter() - t0
        res.append(sitl.exit_stats["t"] / wall)
    print(f"max speed {label:42s} {statistics.median(res):6.1f} x real time")


def bench_latency() -> None:
    with SitlProcess(speed=1.0) as sitl:
        lat = []
        for _ in range(40):
            sitl.drain(0)
            t = time.perf_counter()
            ack = sitl.command_long(
                0, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION
            )
            assert ack is not None
            lat.append((time.perf_counter() - t) * 1e3)
        print(f"COMMAND_LONG -> COMMAND_ACK (speed 1)  {statistics.median(lat):6.2f} ms median")
    args = ["--lockstep", "--lockstep-dt", "0.02"]
    with SitlProcess(speed=1.0, args=args) as sitl:
        last = 0
        lat = []
        t_start = time.perf_counter()
        for _ in range(300):
            t = time.perf_counter()
            sitl.send_velocity(0, 0.0, 0.0, 0.0)
            m = sitl.recv(
                0,
                "LOCAL_POSITION_NED",
                timeout=2.0,
                condition=lambda m, last=last: m.time_boot_ms > last,
            )
            assert m is not None
            last = m.time_boot_ms
            lat.append((time.perf_counter() - t) * 1e3)
        ticks = 300 / (time.perf_counter() - t_start)
        print(
            f"lockstep setpoint -> new state        {statistics.median(lat):6.2f} ms median"
            f" ({ticks:.0f} ticks/s = {ticks * 0.02:.1f}x real time at 50 Hz)"
        )


if __name__ == "__main__":
    bench_decode()
    bench_latency()
    from flightlab.processes import TEST_RATES
    from sim.sitl.telemetry import ONBOARD_RATES

    bench_speed(None, 1, dict(ONBOARD_RATES), "1 vehicle, PX4 onboard rates")
    bench_speed(None, 1, dict(TEST_RATES), "1 vehicle, test rates")
    bench_speed("crossing-fast", 1, dict(TEST_RATES), "1 vehicle + obstacle points/poses")
    bench_speed(None, 4, dict(TEST_RATES), "4 vehicles, test rates")
