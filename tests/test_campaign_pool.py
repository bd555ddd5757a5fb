"""The local pool: the same rows as one process, and it stops with no process left behind
(Ctrl-C, a worker killed, the parent killed). Real processes, no mocks."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from flightlab.campaign.backends import run_local, run_serial
from flightlab.campaign.spec import load_campaign
from tests.test_campaign import TINY, assert_rows_equal


def _descendants(pid: int) -> set[int]:
    """Live (not zombie) processes below ``pid``, from /proc."""
    parents: dict[int, int] = {}
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat") as fh:
                stat = fh.read()
        except OSError:
            continue
        fields = stat.rpartition(")")[2].split()
        if fields[0] != "Z":
            parents[int(name)] = int(fields[1])
    found, frontier = set(), {pid}
    while frontier:
        frontier = {p for p, pp in parents.items() if pp in frontier} - found
        found |= frontier
    return found


def _alive(pids: set[int]) -> set[int]:
    left = set()
    for p in pids:
        try:
            with open(f"/proc/{p}/stat") as fh:
                if fh.read().rpartition(")")[2].split()[0] != "Z":
                    left.add(p)
        except OSError:
            pass
    return left


def _wait_gone(pids: set[int], timeout: float = 10.0) -> set[int]:
    deadline = time.monotonic() + timeout
    while _alive(pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    return _alive(pids)


def test_pool_rows_equal_one_process_paper_family():
    """The shipped family's first runs: the pool's rows (any order, any worker) are the
    rows of one process, bit for bit."""
    spec = load_campaign("paper-family").with_overrides(runs=8)
    one = list(run_serial(spec, range(8)))
    assert all(r["status"] == "ok" for r in one), [r["error"] for r in one]
    pooled = list(run_local(spec, range(8), workers=2))
    assert sorted(r["index"] for r in pooled) == list(range(8))
    assert_rows_equal(pooled, one)
    three = list(run_local(spec, [7, 3, 5, 1, 0, 2, 6, 4], workers=3))
    assert_rows_equal(three, one)


def test_pool_from_a_threaded_parent_gives_the_same_rows():
    """With another thread alive the pool does not fork this process (the fork server)."""
    stop = threading.Event()
    thread = threading.Thread(target=stop.wait, daemon=True)
    thread.start()
    try:
        pooled = list(run_local(TINY, range(TINY.runs), workers=2))
    finally:
        stop.set()
        thread.join()
    assert_rows_equal(pooled, list(run_serial(TINY, range(TINY.runs))))


def _campaign_process(tmp_path, workers: int) -> tuple[subprocess.Popen, object]:
    spec_file = tmp_path / "tiny.toml"
    spec_file.write_text(TINY.with_overrides(runs=200).to_toml())
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "flightlab.campaign.cli", "run", str(spec_file), "--out"]
    cmd += [str(out), "--workers", str(workers), "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    csv = out / "results.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if csv.exists() and csv.read_text().count("\n") >= 4:  # header + 3 rows
            break
        time.sleep(0.05)
    return proc, csv


@pytest.mark.parametrize("how", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_pool_leaves_no_process(tmp_path, how):
    proc, _ = _campaign_process(tmp_path, workers=3)
    try:
        children = _descendants(proc.pid)
        assert children, "the pool started no worker process"
        proc.send_signal(how)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "Traceback" not in err, err
    assert not _wait_gone(children), "workers outlived the interrupted campaign"


def test_killed_parent_takes_its_workers_with_it(tmp_path):
    proc, _ = _campaign_process(tmp_path, workers=2)
    try:
        children = _descendants(proc.pid)
        assert children, "the pool started no worker process"
        proc.kill()
        proc.wait(timeout=30)
        assert not _wait_gone(children), "orphan workers after the parent was killed"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for p in _alive(children if "children" in locals() else set()):
            os.kill(p, signal.SIGKILL)


def test_killed_worker_stops_the_pool_with_an_error():
    """A worker that dies (OOM killer, segfault) takes runs with it: the pool says so
    instead of hanging or silently dropping them, and leaves no process behind."""
    before = _descendants(os.getpid())  # e.g. a fork server another test started
    spec = TINY.with_overrides(runs=200)
    rows = run_local(spec, range(200), workers=2)
    first = next(rows)
    assert first["status"] == "ok"
    children = _descendants(os.getpid()) - before
    assert children
    for p in children:
        os.kill(p, signal.SIGKILL)
    with pytest.raises(RuntimeError, match="terminated"):
        for _ in rows:
            pass
    assert not _wait_gone(children)
    assert not _descendants(os.getpid()) - before


def test_pool_gives_back_the_callers_blas_threads():
    """The parent flies runs with one BLAS thread, and restores its own count after."""
    from flightlab.campaign.backends import restore_blas_threads, set_blas_threads

    mine = set_blas_threads(2)
    try:
        list(run_local(TINY, range(3), workers=2))
        after = set_blas_threads(2)
        assert [prev for _, prev in after] == [2] * len(after)
    finally:
        restore_blas_threads(mine)


def _take_the_lock_and_die(lock) -> None:
    lock.acquire()
    os._exit(9)


def test_a_claim_behind_a_worker_killed_holding_the_lock_stops():
    """A worker killed inside its claim of the next run leaves the shared lock taken:
    the others must notice (the pool's check) rather than wait for ever."""
    import multiprocessing

    from flightlab.campaign.backends import PoolError, _claims

    ctx = multiprocessing.get_context("fork")
    lock, counter = ctx.Lock(), ctx.RawValue("q", 0)
    holder = ctx.Process(target=_take_the_lock_and_die, args=(lock,))
    holder.start()
    holder.join(30)

    def check() -> None:
        if holder.exitcode not in (None, 0):
            raise PoolError(f"worker terminated, exit code {holder.exitcode}")

    with pytest.raises(PoolError, match="terminated"):
        next(_claims([4, 5], counter, lock, check))


def test_fork_pool_loads_the_lazy_sampling_kernel_before_forking():
    """The children inherit the compiled obstacle sampling: the types the parent warmed
    are all that runs give it (a new one would be loaded again by every worker)."""
    from flightlab.campaign import backends
    from flightlab.campaign.execute import execute_run
    from flightlab.campaign.spec import load_campaign
    from flightvf import motion_kernel

    if not hasattr(motion_kernel._rigid_samples, "signatures"):
        pytest.skip("needs numba")
    backends._warm_lazy_kernels()
    warmed = set(motion_kernel._rigid_samples.signatures)
    assert len(warmed) == 2
    spec = load_campaign("paper-family")
    for i in range(6):  # 1-3 obstacles: whole arrays and stacked slices
        assert execute_run(spec, i)["status"] == "ok"
    assert set(motion_kernel._rigid_samples.signatures) == warmed


def _report_blas_threads(queue) -> None:
    from flightlab.campaign.backends import set_blas_threads

    queue.put([previous for _, previous in set_blas_threads(1)])


def test_a_worker_forked_after_the_parent_limited_blas_inherits_one_thread():
    """What lets a forked pool worker skip setting its BLAS threads again."""
    import multiprocessing

    from flightlab.campaign.backends import restore_blas_threads, set_blas_threads

    ctx = multiprocessing.get_context("fork")
    mine = set_blas_threads(2)
    try:
        if not mine:
            pytest.skip("no OpenBLAS loaded")
        for count in (2, 1):  # 2: inherited, not read again from OPENBLAS_NUM_THREADS
            set_blas_threads(count)
            queue = ctx.Queue()
            proc = ctx.Process(target=_report_blas_threads, args=(queue,))
            proc.start()
            counts = queue.get(timeout=30)
            proc.join(10)
            assert counts and all(c == count for c in counts), (count, counts)
    finally:
        restore_blas_threads(mine)
