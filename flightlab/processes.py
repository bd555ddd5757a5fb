"""Child processes: the simulator and the commander started as programs, the one launcher
used by the demo (``flightlab.demo``), the tests (``tests/sitl_process.py``,
``tests/flight_harness.py``) and the benchmarks (``bench/``).

It lives on the top floor because it starts both ``sim`` and ``bridge`` (as processes:
it imports neither). Every child

- runs ``python -m <module>`` from the project root with the project on PYTHONPATH,
  so that relative module paths resolve whatever the caller's directory (the caller
  passes absolute file paths: see :func:`absolute`);
- has its stdout read line by line by a thread (``lines``, and a queue for
  :meth:`ChildProcess.next_line`), its stderr merged or written to a log file;
- is waited for with bounds only (``wait_for``, ``wait``, ``stop`` take timeouts);
- is stopped on :meth:`ChildProcess.stop` (a signal, then SIGKILL after a timeout),
  on leaving its ``with`` block, and at interpreter exit if still running.

:class:`SitlProcess` is the simulator (``python -m sim.sitl.cli``) with optional
pymavlink client links, on free loopback ports; :class:`CommanderProcess` is
``python -m bridge.cli``.

How :class:`SitlProcess` avoids port clashes (several people run tests on one machine):
for each vehicle it first binds a pymavlink ``udpin`` connection on 127.0.0.1 port 0
(the kernel picks a free port) and passes those ports to the simulator as
``--api-ports``; the simulator binds its own local ports as 0 too and sends from
there. The connection learns the simulator's address from its first packet, so
:meth:`SitlProcess.start` waits for a HEARTBEAT from every vehicle before returning,
and (``wait_ready=True``, the default) until SYS_STATUS reports the pre-arm check
healthy, so the vehicle can be armed at once. No GCS link is opened unless ``gcs=True``.
With ``connect=False`` it opens no links and sends to ``api_ports`` (e.g. the ports a
commander listens on, from :func:`free_udp_ports`).
"""

from __future__ import annotations

import atexit
import json
import os
import queue
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import weakref
from collections.abc import Callable, Sequence
from pathlib import Path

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


def absolute(path: str | os.PathLike) -> Path:
    """A path as the shell user meant it: relative to *this* process's directory, made
    absolute before it is handed to a child that runs in the project root."""
    return Path(os.path.abspath(os.path.expanduser(os.fspath(path))))


def child_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of a child: this one, the project first on PYTHONPATH, MAVLink 2."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("MAVLINK20", "1")
    env.update(extra or {})
    return env


def python_module(module: str, *args: str) -> list[str]:
    """``python -m module args...`` with this interpreter."""
    return [sys.executable, "-m", module, *args]


_LIVE: weakref.WeakSet[ChildProcess] = weakref.WeakSet()


@atexit.register
def _kill_leftovers() -> None:
    for child in list(_LIVE):
        child.kill()


class ChildProcess:
    """One child process; see the module docstring.

    ``log_path``: where its output goes (stdout lines, and stderr: merged into stdout
    with ``stderr="merge"``, written straight to the log with ``stderr="log"``, so that
    stdout carries only the lines the caller parses). ``name`` is used in messages.
    """

    def __init__(
        self,
        cmd: Sequence[str],
        *,
        log_path: str | os.PathLike | None = None,
        stderr: str = "merge",
        cwd: str | os.PathLike = ROOT,
        env: dict[str, str] | None = None,
        name: str = "process",
    ) -> None:
        if stderr not in ("merge", "log"):
            raise ValueError(f"stderr must be 'merge' or 'log', got {stderr!r}")
        if stderr == "log" and log_path is None:
            raise ValueError("stderr='log' needs a log_path")
        self.cmd = list(cmd)
        self.name = name
        self.log_path = Path(log_path) if log_path is not None else None
        self.lines: list[str] = []
        self._queue: queue.Queue[str] = queue.Queue()
        self._log = open(self.log_path, "w") if self.log_path else None  # noqa: SIM115
        self._log_lock = threading.Lock()
        self._log_stdout = stderr == "merge"
        self.proc = subprocess.Popen(
            self.cmd,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT if stderr == "merge" else self._log,
            text=True,
            env=child_env() if env is None else env,
            cwd=cwd,
        )
        _LIVE.add(self)
        self._reader = threading.Thread(target=self._read, name=f"{name}-stdout", daemon=True)
        self._reader.start()

    # ------------------------------------------------------------------ output
    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            if self._log_stdout:
                with self._log_lock:
                    if self._log is not None:
                        self._log.write(line + "\n")
                        self._log.flush()
            self.lines.append(line)
            self._queue.put(line)

    def next_line(self, timeout: float) -> str | None:
        """The next stdout line not yet taken, or None after ``timeout`` s."""
        try:
            return self._queue.get(timeout=max(0.0, timeout))
        except queue.Empty:
            return None

    def wait_for_line(self, match: Callable[[str], bool] | str, timeout: float) -> str | None:
        """The first stdout line (from the queue) for which ``match`` holds, or that starts
        with ``match``; None after ``timeout`` s or once the process ended without one."""
        test = match if callable(match) else (lambda ln: ln.startswith(match))
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            line = self.next_line(min(left, 0.2))
            if line is None:
                if not self.alive() and not self._reader.is_alive() and self._queue.empty():
                    return None
                continue
            if test(line):
                return line

    def wait_for(self, text: str, timeout: float) -> bool:
        """True once any line so far contains ``text`` (False on timeout or exit)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(text in ln for ln in list(self.lines)):
                return True
            if self.proc.poll() is not None:
                self._reader.join(1.0)
                break
            time.sleep(0.02)
        return any(text in ln for ln in list(self.lines))

    @property
    def text(self) -> str:
        return "\n".join(self.lines)

    def log_tail(self, n: int = 5) -> list[str]:
        """The last ``n`` non-empty lines of the log (or of stdout without a log)."""
        lines = self.lines
        if self.log_path is not None and self.log_path.exists():
            try:
                lines = self.log_path.read_text(errors="replace").splitlines()
            except OSError:
                pass
        return [ln for ln in lines if ln.strip()][-n:]

    # ------------------------------------------------------------------ lifetime
    def alive(self) -> bool:
        return self.proc.poll() is None

    @property
    def returncode(self) -> int | None:
        return self.proc.poll()

    def wait(self, timeout: float) -> int | None:
        """The exit code, or None if it is still running after ``timeout`` wall seconds."""
        try:
            rc = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None
        self._reader.join(2.0)
        return rc

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 5.0) -> int | None:
        """Send ``sig`` (if running), wait ``timeout`` s, then SIGKILL; close the log."""
        if self.proc.poll() is None:
            try:
                self.proc.send_signal(sig)
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5.0)
            except ProcessLookupError:
                pass
        self._reader.join(2.0)
        with self._log_lock:
            if self._log is not None:
                self._log.close()
                self._log = None
        _LIVE.discard(self)
        return self.proc.returncode

    def kill(self) -> int | None:
        """SIGKILL now (if running) and close the log."""
        return self.stop(signal.SIGKILL, timeout=5.0)

    def __enter__(self) -> ChildProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


# ---------------------------------------------------------------------------
# The commander
# ---------------------------------------------------------------------------


class CommanderProcess(ChildProcess):
    """``python -m bridge.cli MISSION --connect udpin:127.0.0.1:PORT ...`` as a process;
    its output (stdout and stderr) collected line by line and, with ``log_path``, logged."""

    def __init__(
        self,
        mission: str | os.PathLike,
        port: int,
        log_dir: str | os.PathLike,
        rate: float,
        *extra: str,
        log_path: str | os.PathLike | None = None,
    ) -> None:
        cmd = python_module(
            "bridge.cli", str(absolute(mission)),
            "--connect", f"udpin:127.0.0.1:{port}", "--rate", f"{rate:g}",
            "--log-dir", str(absolute(log_dir)), *extra,
        )  # fmt: skip
        super().__init__(cmd, log_path=log_path, stderr="merge", name="commander")


# ---------------------------------------------------------------------------
# The simulator
# ---------------------------------------------------------------------------


class SitlError(RuntimeError):
    """The simulator did not start, or did not answer in time."""


class SitlProcess:
    """One simulator process with ``vehicles`` vehicles; see the module docstring.

    Usage::

        with SitlProcess("crossing-fast", vehicles=2, speed=5.0) as sitl:
            mav = sitl.mav(0)               # pymavlink connection to vehicle 0 (sysid 1)
            msg = sitl.recv(0, "LOCAL_POSITION_NED", timeout=2.0)
        print(sitl.exit_stats)              # the simulator's FLIGHTVF-SIM EXIT counters

    It also stops by itself after ``wall_timeout`` seconds or when this process is gone
    (``--watch-pid``). Its stderr goes to ``log_path`` (a temporary file by default);
    ``exit_stats`` holds the parsed EXIT line. ``rates``: ``--rate NAME=HZ`` stream
    rates (default :data:`TEST_RATES`; ``{}`` keeps the simulator's own).
    """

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
        self.child: ChildProcess | None = None
        self.conns: list = []
        self.gcs_conns: list = []
        self.ready: dict | None = None
        self.exit_stats: dict | None = None

    @property
    def proc(self) -> subprocess.Popen | None:
        return self.child.proc if self.child is not None else None

    # ----------------------------------------------------------- lifecycle
    def command(self) -> list[str]:
        """The simulator command line (ports filled in by :meth:`start`)."""
        cmd = python_module("sim.sitl.cli")
        if self.scenario:
            sc = self.scenario
            # A scenario file given relative to the caller's directory: the simulator
            # runs in the project root, so it gets the absolute path.
            if sc.endswith(".toml") and not os.path.isabs(sc):
                sc = str(absolute(sc))
            cmd.append(sc)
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

    def reason(self) -> str:
        """Why the simulator stopped, from its log: its last line (a one-line error)."""
        tail = self.child.log_tail(1) if self.child is not None else []
        return tail[-1] if tail else "no output"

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
        self.child = ChildProcess(cmd, log_path=self.log_path, stderr="log", name="simulator")
        deadline = time.monotonic() + self.ready_timeout
        line = self.child.wait_for_line(READY, self.ready_timeout)
        if line is None:
            rc = self.child.wait(0.5)
            state = f"exit code {rc}" if rc is not None else "still starting"
            raise SitlError(
                f"simulator not ready after {self.ready_timeout:g} s ({state}): "
                f"{self.reason()} [log: {self.log_path}]"
            )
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
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil

        return mavutil.mavlink_connection(
            "udpin:127.0.0.1:0",
            source_system=CLIENT_SYSID,
            source_component=CLIENT_COMPID,
            dialect="ardupilotmega",
        )

    def alive(self) -> bool:
        return self.child is not None and self.child.alive()

    def stop(self) -> int | None:
        """Stop the simulator (SIGTERM, then SIGKILL after 5 s); returns its exit code."""
        rc = None
        if self.child is not None:
            rc = self.child.stop(signal.SIGTERM, timeout=5.0)
            if self.exit_stats is None:
                for line in reversed(self.child.lines):
                    if line.startswith(EXIT):
                        self.exit_stats = json.loads(line[len(EXIT) :])
                        break
        for c in self.conns + self.gcs_conns:
            try:
                c.close()
            except OSError:
                pass
        self.conns, self.gcs_conns = [], []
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
