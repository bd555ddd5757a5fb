"""Start the real simulator (``python -m sim.sitl.cli``) for a test, on free loopback ports.

Usage::

    from tests.sitl_process import SitlProcess

    with SitlProcess("crossing-fast", vehicles=2, speed=5.0) as sitl:
        mav = sitl.mav(0)               # pymavlink connection to vehicle 0 (sysid 1)
        mav.mav.command_long_send(1, 1, ...)
        msg = sitl.recv(0, "LOCAL_POSITION_NED", timeout=2.0)
    print(sitl.exit_stats)              # the simulator's FLIGHTVF-SIM EXIT counters

How it avoids port clashes (several people run tests on one machine): for each
vehicle the helper first binds a pymavlink ``udpin`` connection on 127.0.0.1 port 0
(the kernel picks a free port) and passes those ports to the simulator as
``--api-ports``; the simulator binds its own local ports as 0 too and sends from
there. The connection learns the simulator's address from its first packet, so
:meth:`SitlProcess.start` waits for a HEARTBEAT from every vehicle before returning,
and (``wait_ready=True``, the default) until SYS_STATUS reports the pre-arm check
healthy, so the vehicle can be armed at once.
No GCS link is opened unless ``gcs=True`` (then it goes to a free port as well).

The process is always stopped: on ``__exit__`` (SIGTERM, then SIGKILL after 5 s),
and it also stops by itself after ``wall_timeout`` seconds or when the test process
is gone (``--watch-pid``). Its stderr goes to ``log_path`` (a temporary file by
default) for post-mortems; ``exit_stats`` holds the parsed EXIT line.

For the commander: pass ``connect=False`` to skip the helper's own connections and
give the simulator explicit ports with ``api_ports=[...]`` (e.g. ports your
commander will listen on, from :func:`free_udp_ports`).
"""

from __future__ import annotations

import json
import os
import queue
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402 (MAVLINK20 must be set first)

ROOT = Path(__file__).resolve().parents[1]
READY = "FLIGHTVF-SIM READY"
EXIT = "FLIGHTVF-SIM EXIT"
CLIENT_SYSID = 255
CLIENT_COMPID = 190  # MAV_COMP_ID_MISSIONPLANNER, what ground stations use
PREARM_BIT = 0x10000000  # MAV_SYS_STATUS_PREARM_CHECK
# Every vehicle streams to the one GCS port (~250 datagrams/s each at speed 5); the
# default buffer (~200 small datagrams on Linux) overflows in under half a second.
GCS_RCVBUF_BYTES = 1 << 20

# Test-friendly stream rates: enough to fly by, cheap to parse on a shared machine.
TEST_RATES = {
    "ATTITUDE": 10,
    "ATTITUDE_QUATERNION": 10,
    "GLOBAL_POSITION_INT": 5,
    "LOCAL_POSITION_NED": 20,
    "ALTITUDE": 2,
    "VFR_HUD": 2,
    "TIMESYNC": 1,
}


def free_udp_ports(n: int) -> list[int]:
    """n currently free UDP ports on 127.0.0.1 (bound together, then released)."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


class SitlError(RuntimeError):
    """The simulator did not start, or did not answer in time."""


class SitlProcess:
    """One simulator process with ``vehicles`` vehicles; see the module docstring."""

    def __init__(
        self,
        scenario: str | None = None,
        *,
        vehicles: int = 1,
        speed: float | str = 5.0,
        autopilot: str = "px4",
        args: list[str] | tuple[str, ...] = (),
        rates: dict[str, float] | None = None,
        gcs: bool = False,
        connect: bool = True,
        api_ports: list[int] | None = None,
        signing_passphrase: str | None = None,
        wait_ready: bool = True,
        ready_timeout: float = 30.0,
        wall_timeout: float = 300.0,
        log_path: str | Path | None = None,
    ) -> None:
        self.scenario = scenario
        self.vehicles = vehicles
        self.speed = speed
        self.autopilot = autopilot
        self.extra = list(args)
        self.rates = dict(TEST_RATES if rates is None else rates)
        self.gcs = gcs
        self.connect = connect
        self.api_ports = api_ports
        self.signing_passphrase = signing_passphrase
        self.wait_ready = wait_ready
        self.ready_timeout = ready_timeout
        self.wall_timeout = wall_timeout
        self.log_path = Path(log_path) if log_path else None
        self.proc: subprocess.Popen | None = None
        self.conns: list = []
        self.gcs_conns: list = []
        self.ready: dict | None = None
        self.exit_stats: dict | None = None
        self._lines: queue.Queue[str] = queue.Queue()
        self._log = None

    # ----------------------------------------------------------- lifecycle
    def command(self) -> list[str]:
        """The simulator command line (ports filled in by :meth:`start`)."""
        cmd = [sys.executable, "-m", "sim.sitl.cli"]
        if self.scenario:
            cmd.append(self.scenario)
        cmd += ["-n", str(self.vehicles), "--speed", str(self.speed)]
        cmd += ["--autopilot", self.autopilot, "--api-local-ports", ",".join(["0"] * self.vehicles)]
        cmd += ["--watch-pid", str(os.getpid()), "--wall-timeout", str(self.wall_timeout)]
        for name, hz in self.rates.items():
            cmd += ["--rate", f"{name}={hz}"]
        if self.signing_passphrase:
            cmd += ["--signing-passphrase", self.signing_passphrase]
        return cmd + self.extra

    def start(self) -> SitlProcess:
        try:
            self._start()
        except BaseException:
            self.stop()
            raise
        return self

    def _start(self) -> None:
        if self.connect:
            self.conns = [self._bind() for _ in range(self.vehicles)]
            ports = [c.port.getsockname()[1] for c in self.conns]
        else:
            ports = self.api_ports or free_udp_ports(self.vehicles)
        self.api_ports = ports
        cmd = self.command() + ["--api-ports", ",".join(map(str, ports))]
        if self.gcs:
            self.gcs_conns = [self._bind()]
            try:
                self.gcs_conns[0].port.setsockopt(
                    socket.SOL_SOCKET, socket.SO_RCVBUF, GCS_RCVBUF_BYTES
                )
            except OSError:
                pass  # (the kernel caps it at net.core.rmem_max; tests drain first)
            cmd += ["--gcs-port", str(self.gcs_conns[0].port.getsockname()[1])]
            cmd += ["--gcs-local-ports", ",".join(["0"] * self.vehicles)]
        else:
            cmd += ["--no-gcs"]
        if self.log_path is None:
            fd, name = tempfile.mkstemp(prefix="flightvf-sim-", suffix=".log")
            os.close(fd)
            self.log_path = Path(name)
        self._log = open(self.log_path, "w")  # noqa: SIM115 (closed in stop)
        env = dict(os.environ)
        env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
        self.proc = subprocess.Popen(
            cmd,
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=self._log,
            text=True,
            env=env,
        )
        threading.Thread(target=self._reader, daemon=True).start()
        deadline = time.monotonic() + self.ready_timeout
        while self.ready is None:
            left = deadline - time.monotonic()
            if left <= 0 or self.proc.poll() is not None:
                raise SitlError(
                    f"simulator not ready (rc={self.proc.poll()}); log: {self.log_path}"
                )
            try:
                line = self._lines.get(timeout=min(left, 0.5))
            except queue.Empty:
                continue
            if line.startswith(READY):
                self.ready = json.loads(line[len(READY) :])
        for i, c in enumerate(self.conns):
            hb = c.recv_match(
                type="HEARTBEAT", blocking=True, timeout=max(0.1, deadline - time.monotonic())
            )
            if hb is None:
                raise SitlError(f"no HEARTBEAT from vehicle {i}; log: {self.log_path}")
            if (
                self.wait_ready
                and self.recv(
                    i,
                    "SYS_STATUS",
                    timeout=max(0.1, deadline - time.monotonic()),
                    condition=lambda m: m.onboard_control_sensors_health & PREARM_BIT,
                )
                is None
            ):
                raise SitlError(f"vehicle {i} never passed pre-arm checks; log: {self.log_path}")

    def _bind(self):
        return mavutil.mavlink_connection(
            "udpin:127.0.0.1:0",
            source_system=CLIENT_SYSID,
            source_component=CLIENT_COMPID,
            dialect="ardupilotmega",
        )

    def _reader(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            self._lines.put(line.rstrip("\n"))

    def stop(self) -> int | None:
        """Stop the simulator (SIGTERM, then SIGKILL); returns its exit code."""
        rc = None
        if self.proc is not None:
            if self.proc.poll() is None:
                self.proc.terminate()
                try:
                    self.proc.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait(timeout=5.0)
            rc = self.proc.returncode
            deadline = time.monotonic() + 2.0
            while self.exit_stats is None and time.monotonic() < deadline:
                try:
                    line = self._lines.get(timeout=0.1)
                except queue.Empty:
                    if self.proc.stdout is None or self.proc.stdout.closed:
                        break
                    continue
                if line.startswith(EXIT):
                    self.exit_stats = json.loads(line[len(EXIT) :])
        for c in self.conns + self.gcs_conns:
            try:
                c.close()
            except OSError:
                pass
        if self._log is not None:
            self._log.close()
            self._log = None
        return rc

    def __enter__(self) -> SitlProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------ helpers
    def mav(self, i: int = 0):
        """The pymavlink connection to vehicle i (its ``.mav`` sends messages)."""
        return self.conns[i]

    def sysid(self, i: int = 0) -> int:
        assert self.ready is not None
        return self.ready["vehicles"][i]["sysid"]

    def recv(self, i: int, type, timeout: float = 5.0, condition=None, sysid: int | None = None):
        """The next message of ``type`` (a name or list) from vehicle i's system, or None.

        ``sysid`` selects another source system on the same link (e.g. 200, obstacles).
        """
        want = self.sysid(i) if sysid is None else sysid
        deadline = time.monotonic() + timeout
        conn = self.conns[i]
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            m = conn.recv_match(type=type, blocking=True, timeout=left)
            if m is None:
                return None
            if m.get_srcSystem() != want:
                continue
            if condition is None or condition(m):
                return m

    def drain(self, i: int = 0) -> int:
        """Discard everything already received from vehicle i's link; returns the count."""
        n = 0
        while self.conns[i].recv_match(blocking=False) is not None:
            n += 1
        return n

    def latest(self, i: int, type: str, timeout: float = 5.0, **kw):
        """A ``type`` message sent after this call (drains older traffic first)."""
        self.drain(i)
        return self.recv(i, type, timeout=timeout, **kw)

    def command_long(self, i: int, command: int, *params: float, timeout: float = 5.0):
        """Send COMMAND_LONG to vehicle i; returns its COMMAND_ACK (or None)."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        # A socket left unread fills in about half a second of telemetry, and the
        # kernel then drops the very ACK we wait for: empty it first.
        self.drain(i)
        self.conns[i].mav.command_long_send(self.sysid(i), 1, command, 0, *p)
        return self.recv(
            i, "COMMAND_ACK", timeout=timeout, condition=lambda a: a.command == command
        )

    def send_velocity(
        self,
        i: int,
        vn: float,
        ve: float,
        vd: float,
        type_mask: int | None = None,
        frame: int = 1,
        yaw: float = 0.0,
        yaw_rate: float = 0.0,
    ) -> None:
        """SET_POSITION_TARGET_LOCAL_NED with a NED velocity (velocity-only type_mask)."""
        if type_mask is None:
            type_mask = 0b110111000111  # ignore position, acceleration, yaw, yaw rate
        self.conns[i].mav.set_position_target_local_ned_send(
            0, self.sysid(i), 1, frame, type_mask, 0, 0, 0, vn, ve, vd, 0, 0, 0, yaw, yaw_rate
        )

    def enter_offboard(
        self,
        i: int = 0,
        vn: float = 0.0,
        ve: float = 0.0,
        vd: float = 0.0,
        seconds: float = 0.4,
        attempts: int = 6,
        rate: float = 25.0,
    ):
        """Stream a velocity setpoint, then DO_SET_MODE OFFBOARD; retry while PX4 says
        TEMPORARILY_REJECTED (a loaded machine can stall the stream). Returns the last ACK."""
        ack = None
        for _ in range(attempts):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                self.send_velocity(i, vn, ve, vd)
                time.sleep(1.0 / rate)
            self.send_velocity(i, vn, ve, vd)
            ack = self.command_long(i, 176, 1, 6)  # DO_SET_MODE, custom, OFFBOARD
            if ack is not None and ack.result != 1:  # 1: MAV_RESULT_TEMPORARILY_REJECTED
                return ack
        return ack

    def log_text(self) -> str:
        return self.log_path.read_text() if self.log_path and self.log_path.exists() else ""
