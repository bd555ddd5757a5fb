"""The one child-process launcher (flightlab.processes): output, logs, bounded waits, and
children that never outlive their parent; bench/ takes it from flightlab, not tests/."""

from __future__ import annotations

import ast
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

from flightlab.processes import ROOT, ChildProcess, SitlError, SitlProcess, absolute


def _py(code: str) -> list[str]:
    return [sys.executable, "-c", code]


def test_bench_imports_nothing_from_tests():
    for path in sorted((ROOT / "bench").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                assert name.split(".")[0] != "tests", f"{path.name} imports {name}"


def test_output_is_collected_and_logged(tmp_path):
    log = tmp_path / "child.log"
    code = "import sys; print('one'); print('err', file=sys.stderr); print('READY 1', flush=True)"
    with ChildProcess(_py(code), log_path=log, name="t") as child:
        assert child.wait_for_line("READY", timeout=20.0) == "READY 1"
        assert child.wait(20.0) == 0
    assert "one" in child.lines and "err" in child.lines  # stderr merged
    assert log.read_text().splitlines() == ["one", "err", "READY 1"]
    assert child.log_tail(1) == ["READY 1"]


def test_stderr_to_the_log_keeps_stdout_clean(tmp_path):
    log = tmp_path / "child.log"
    code = "import sys; print('parse me'); print('noise', file=sys.stderr)"
    child = ChildProcess(_py(code), log_path=log, stderr="log")
    assert child.wait(20.0) == 0
    child.stop()
    assert child.lines == ["parse me"]
    assert "noise" in log.read_text()


def test_waits_are_bounded_and_stop_kills_a_deaf_child():
    code = "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(60)"
    child = ChildProcess(_py(code))
    t0 = time.monotonic()
    assert child.wait_for_line("never", timeout=0.5) is None
    assert child.wait(0.2) is None
    rc = child.stop(signal.SIGTERM, timeout=0.5)  # ignored -> SIGKILL
    assert rc == -signal.SIGKILL and not child.alive()
    assert time.monotonic() - t0 < 10.0


def test_wait_for_line_returns_when_the_child_dies_without_it():
    child = ChildProcess(_py("print('bye')"))
    t0 = time.monotonic()
    assert child.wait_for_line("READY", timeout=30.0) is None
    assert time.monotonic() - t0 < 10.0
    child.stop()


def test_children_are_killed_when_the_parent_exits(tmp_path):
    pid_file = tmp_path / "pid"
    code = (
        "import sys, time; from flightlab.processes import ChildProcess; "
        f"c = ChildProcess([sys.executable, '-c', 'import time; time.sleep(60)']); "
        f"open({str(pid_file)!r}, 'w').write(str(c.proc.pid))"
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    subprocess.run([sys.executable, "-c", code], env=env, timeout=60, check=True)
    pid = int(pid_file.read_text())
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        # a zombie of the exited parent is reaped by init; check its state
        try:
            state = pathlib.Path(f"/proc/{pid}/stat").read_text().split()[2]
        except OSError:
            break
        if state == "Z":
            break
        time.sleep(0.1)
    else:
        os.kill(pid, signal.SIGKILL)
        pytest.fail("the child outlived its parent")


def test_simulator_that_cannot_start_says_why(tmp_path):
    sitl = SitlProcess(
        str(tmp_path / "missing.toml"), connect=False, ready_timeout=60.0, log_path=tmp_path / "s"
    )
    with pytest.raises(SitlError) as exc:
        sitl.start()
    assert "missing.toml" in str(exc.value) and "cannot read file" in str(exc.value)
    assert not sitl.alive()


def test_relative_paths_are_the_callers(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert absolute("runs/x.toml") == tmp_path / "runs" / "x.toml"
    sitl = SitlProcess("runs/x.toml", connect=False)
    assert str(tmp_path / "runs" / "x.toml") in sitl.command()
