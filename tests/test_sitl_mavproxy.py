"""MAVProxy (in its own environment) against the simulator: the flows of issue 15.

MAVProxy is not a dependency: point ``FLIGHTVF_MAVPROXY`` at its ``mavproxy.py``
(e.g. ``python3 -m venv /opt/mavproxy && /opt/mavproxy/bin/pip install MAVProxy``,
then ``FLIGHTVF_MAVPROXY=/opt/mavproxy/bin/mavproxy.py``), or the test is skipped.
MAVProxy reads its commands from a pipe and prints what it got; every wait is bounded.
"""

from __future__ import annotations

import os
import queue
import subprocess
import threading
import time
from pathlib import Path

import pytest

from tests.sitl_process import SitlProcess, free_udp_ports

MAVPROXY = os.environ.get("FLIGHTVF_MAVPROXY", "")
pytestmark = [
    pytest.mark.sitl,
    pytest.mark.timeout(180),
    pytest.mark.skipif(
        not (MAVPROXY and Path(MAVPROXY).exists()), reason="set FLIGHTVF_MAVPROXY to mavproxy.py"
    ),
]

# QGC WPL 110: home, takeoff to 1.5 m, a waypoint 2 m north, return to launch.
WPL = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t47.397742\t8.545594\t488.0\t1
1\t0\t3\t22\t0\t0\t0\t0\t47.397742\t8.545594\t1.5\t1
2\t0\t3\t16\t0\t0\t0\t0\t47.397760\t8.545594\t1.5\t1
3\t0\t3\t20\t0\t0\t0\t0\t0\t0\t0\t1
"""


class _MavProxy:
    def __init__(self, port: int, workdir: Path) -> None:
        self.proc = subprocess.Popen(
            [
                MAVPROXY,
                f"--master=udpin:127.0.0.1:{port}",
                "--nodtr",
                "--source-system=250",
                f"--state-basedir={workdir}",
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=workdir,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def send(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, text: str, timeout: float = 15.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.2)
            except queue.Empty:
                continue
            self.seen.append(line)
            if text in line:
                return line
        raise AssertionError(f"MAVProxy never printed {text!r}; last lines: {self.seen[-15:]}")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)


def test_mavproxy_connect_modes_params_arm_offboard_mission(tmp_path):
    port = free_udp_ports(1)[0]
    (tmp_path / "mission.txt").write_text(WPL)
    with SitlProcess(speed=3.0, connect=False, api_ports=[port]):
        mp = _MavProxy(port, tmp_path)
        try:
            mp.expect("Detected vehicle 1:1", 20)
            n = int(mp.expect("Received", 20).split()[1])  # "Received N parameters"
            assert n >= 40
            mp.send("mode")
            modes = mp.expect("Available modes:")
            assert "OFFBOARD" in modes and "MISSION" in modes and "LOITER" in modes
            mp.send("param show RTL_RETURN_ALT")
            mp.expect("RTL_RETURN_ALT")
            mp.send("wp load mission.txt")
            mp.expect("MISSION_ACK: TYPE_MISSION: ACCEPTED")
            mp.send("wp list")
            mp.expect("Saved 4 waypoints")
            mp.send("arm throttle")
            mp.expect("ARMED")
            # OFFBOARD by DO_SET_MODE with no setpoint stream: PX4 refuses, and so do we.
            mp.send("long DO_SET_MODE 1 6")
            mp.expect("DO_SET_MODE: TEMPORARILY_REJECTED")
            # AUTO.MISSION by DO_SET_MODE (MAVProxy's `mode MISSION` fails on PX4 in
            # MAVProxy itself: it passes PX4's mode tuple as one float).
            mp.send("long DO_SET_MODE 1 4 4")
            mp.expect("DO_SET_MODE: ACCEPTED")
            mp.expect("Mode RTL", 60)  # the RTL item hands over to AUTO.RTL
            mp.expect("DISARMED", 60)
        finally:
            mp.close()
