"""Where runs execute: a local process pool (default, all cores) or a Ray cluster.

Both backends take the campaign and a list of run indices and *yield result rows
as runs finish* (in completion order, not index order; the store and the
report sort by index). The local pool hands out one run at a time from a shared
counter (a run is ~50 ms, a claim a few microseconds); Ray gets small chunks so
that a 10 000-run campaign costs a few thousand tasks, not ten thousand.

``execute_run`` is a pure function of (campaign, index), so a row does not
depend on the backend, the worker, the chunking or the order.
"""

from __future__ import annotations

import importlib
import itertools
import multiprocessing
import os
import signal
import socket
import threading
from collections.abc import Iterator, Sequence
from multiprocessing.connection import wait as wait_ready
from typing import TYPE_CHECKING

from flightlab.campaign.execute import execute_run
from flightlab.campaign.spec import CampaignSpec

if TYPE_CHECKING:  # imported by the first worker_buffers, with the compiled kernels
    from flightvf.runner import RunBuffers

RAY_CONNECT_TIMEOUT = 3.0  # wall s to reach a Ray head before giving up


class BackendError(ValueError):
    """A backend option is unusable (``--workers 0``, a Ray address nothing answers on);
    the message names the option."""


def check_workers(workers: int | None) -> None:
    """``--workers``: None (every core) or an integer >= 1."""
    if workers is None:
        return
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise BackendError(f"--workers: must be an integer >= 1, got {workers!r}")


def check_ray_address(address: str | None, timeout: float = RAY_CONNECT_TIMEOUT) -> None:
    """``--ray-address``: ``auto``, ``local``, ``host:port`` or ``ray://host:port``; an
    explicit address must accept a TCP connection within ``timeout`` s (ray.init itself
    waits minutes on a dead address, deaf to SIGTERM)."""
    if address in (None, "auto", "local"):
        return
    rest = address.removeprefix("ray://")
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host or not port_text.isdigit() or not 1 <= int(port_text) <= 65535:
        raise BackendError(
            f"--ray-address: expected auto, local, host:port or ray://host:port with a port "
            f"in 1..65535, got {address!r}"
        )
    try:
        with socket.create_connection((host.strip("[]"), int(port_text)), timeout=timeout):
            pass
    except TimeoutError:
        raise BackendError(
            f"--ray-address {address}: no answer from {host}:{port_text} within {timeout:g} s"
        ) from None
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise BackendError(
            f"--ray-address {address}: cannot connect to {host}:{port_text} ({reason})"
        ) from None


def _chunks(indices: Sequence[int], size: int) -> list[list[int]]:
    return [list(indices[i : i + size]) for i in range(0, len(indices), size)]


def chunk_size(n_runs: int, workers: int) -> int:
    """About 8 chunks per worker, at most 16 runs each (progress stays live)."""
    return max(1, min(16, n_runs // max(1, 8 * workers)))


def worker_buffers(spec: CampaignSpec) -> RunBuffers | None:
    """The block arrays one worker lends to its kinematic runs, one run after the other
    (``flightvf.runner.RunBuffers``; None in quadrotor mode, which does not use them)."""
    if spec.mode == "sitl":
        return None
    from flightvf.runner import RunBuffers

    return RunBuffers()


def run_chunk(spec: CampaignSpec, indices: list[int]) -> list[dict]:
    buffers = worker_buffers(spec)
    return [execute_run(spec, i, buffers=buffers) for i in indices]


_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")

# What a run imports (the kinematic runner and the compiled field, the in-process
# quadrotor): imported once by the fork server, so that every worker forked from it
# starts with them instead of importing numpy/scipy/numba/pybullet itself.
_PRELOAD = [
    "flightlab.campaign.execute",
    "flightlab.campaign.sensor",
    "flightvf.runner",
    "flightvf.safe_field",
    "flightvf.trace",
]
_PRELOAD_TEAM = ["flightvf.multirobot"]  # ~10 ms, for the parent to import only when used
_PRELOAD_SITL = ["flightlab.campaign.sitl", "flightlab.fly", "flightvf.outer_loop", "sim.world"]


class PoolError(RuntimeError):
    """A worker process of the local pool died (killed, crashed): the runs it held are
    lost, so the pool stops rather than return a campaign with holes in it."""


def _die_with_parent(parent: int) -> None:
    """Ask the kernel to kill this worker when its parent dies (Linux), so that a
    SIGKILLed campaign leaves no worker running on; if the parent is already gone
    (died before the request), exit now."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the parent's pipe still ends the worker
        pass
    if os.getppid() != parent:
        os._exit(1)


def _worker_init() -> None:
    """ProcessPoolExecutor initializer (the fork-server path): die with the fork server,
    which dies with the campaign; one BLAS thread."""
    _die_with_parent(os.getppid())
    _limit_threads()


def _limit_threads(blas: bool = True) -> None:
    """One BLAS thread per worker: the pool already uses every core.

    The environment variables only act on a library loaded after them (the fork
    server's); a process with OpenBLAS loaded is also told directly, through its
    ``*_set_num_threads`` entry point (``blas=False``: a worker forked after its parent
    did that inherits the count).
    """
    for var in _THREAD_VARS:
        os.environ.setdefault(var, "1")
    if blas:
        set_blas_threads(1)


# (set, get) entry points of the OpenBLAS builds numpy and scipy ship
_BLAS_ENTRIES = (
    ("openblas_set_num_threads", "openblas_get_num_threads"),
    ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
    ("openblas_set_num_threads64_", "openblas_get_num_threads64_"),
)


def set_blas_threads(count: int) -> list[tuple]:
    """Set the thread count of every OpenBLAS loaded in this process; returns
    ``[(setter, previous count)]``, for :func:`restore_blas_threads`."""
    changed = []
    try:
        import ctypes

        with open("/proc/self/maps") as maps:
            paths = {line.split()[-1] for line in maps if "openblas" in line.lower()}
        for path in sorted(paths):
            lib = ctypes.CDLL(path)
            for set_name, get_name in _BLAS_ENTRIES:
                setter = getattr(lib, set_name, None)
                if setter is not None:
                    getter = getattr(lib, get_name, None)
                    changed.append((setter, getter() if getter is not None else None))
                    setter(count)
                    break
    except (OSError, ValueError, IndexError):  # no /proc, no OpenBLAS: nothing to limit
        pass
    return changed


def restore_blas_threads(changed: list[tuple]) -> None:
    for setter, previous in changed:
        if previous is not None and previous > 0:
            setter(previous)


def _pool_context(mode: str, teams: bool = False):
    """``fork`` from this process if it is single-threaded, else a preloaded fork server.

    With no other thread in this process (the CLI without a progress thread, a
    script), the workers are forked from it after it imported what a run needs:
    they start in milliseconds with every module (and the compiled kernels) loaded,
    sharing their pages copy-on-write (:func:`_fork_pool` forks from the calling
    thread before it starts any other). With threads (Ray, a GUI) forking is unsafe,
    and the fork server below is used.

    Why the pool used to be slower than one process: every worker imported numpy,
    scipy, numba (and the compiled kernels) and the main module again on its first
    chunk (seconds on a loaded 2-core machine, for each pool), and OpenBLAS read its
    thread count when the *server* imported numpy -- the workers' initializer set
    OPENBLAS_NUM_THREADS=1 too late, so each worker could run a 2-thread BLAS on 2
    cores. The server is therefore started with the thread variables set and the
    run's modules (and ``__main__``, as the workers would import it anyway) preloaded.
    """
    from multiprocessing import forkserver

    modules = [*_PRELOAD, *(_PRELOAD_SITL if mode == "sitl" else [])]
    modules += _PRELOAD_TEAM if teams else []
    if threading.active_count() == 1 and "fork" in multiprocessing.get_all_start_methods():
        for name in modules:
            importlib.import_module(name)
        _warm_lazy_kernels()
        return multiprocessing.get_context("fork")
    ctx = multiprocessing.get_context("forkserver")
    preload = ["__main__", *modules]
    ctx.set_forkserver_preload(preload)
    saved = {var: os.environ.get(var) for var in _THREAD_VARS}
    try:
        for var in _THREAD_VARS:
            os.environ.setdefault(var, "1")
        forkserver.ensure_running()  # no-op if this process already runs one
    finally:
        for var, value in saved.items():
            if value is None:
                os.environ.pop(var, None)
            else:
                os.environ[var] = value
    return ctx


def _warm_lazy_kernels() -> None:
    """Load the compiled obstacle sampling (``flightvf.motion_kernel``, compiled on first
    use) for the argument types a run gives it, before the pool forks: loaded inside
    the first run instead, it was loaded again by every forked worker (7 ms each on a
    quiet machine, several times that on a loaded one)."""
    import numpy as np

    from flightvf.motion_kernel import rigid_samples

    body = np.zeros((1, 3))
    body.setflags(write=False)  # as an obstacle's body points
    one = np.zeros((2, 3))
    times = np.zeros(2)
    rigid_samples(body, times, one, one, 0.0)  # whole arrays
    pts, vel = np.empty((2, 3, 3)), np.empty((2, 3, 3))
    rigid_samples(body, times, one, one, 0.0, (pts[:, :1], vel[:, :1]))  # a stacked slice


def run_serial(spec: CampaignSpec, indices: Sequence[int]) -> Iterator[dict]:
    """In this process, one after the other (debugging, replay)."""
    buffers = worker_buffers(spec)
    for i in indices:
        yield execute_run(spec, i, buffers=buffers)


def run_local(
    spec: CampaignSpec, indices: Sequence[int], workers: int | None = None
) -> Iterator[dict]:
    """A local process pool with ``workers`` processes (default: every core).

    From a single-threaded process the pool is this process plus ``workers - 1``
    forked children (:func:`_fork_pool`); with threads alive it is a
    ``ProcessPoolExecutor`` on the preloaded fork server (:func:`_server_pool`).
    """
    check_workers(workers)
    indices = list(indices)
    if not indices:
        return
    workers = workers or os.cpu_count() or 1
    if workers == 1:
        yield from run_serial(spec, indices)
        return
    ctx = _pool_context(spec.mode, teams=spec.agents.high > 1)
    if ctx.get_start_method() == "fork":
        yield from _fork_pool(ctx, spec, indices, workers)
    else:
        yield from _server_pool(ctx, spec, indices, workers)


def _claims(indices: Sequence[int], counter, lock, check=None) -> Iterator[int]:
    """The next unclaimed run of ``indices``, for whichever process asks first.

    ``check()`` runs while the lock is awaited: a worker killed inside its claim
    leaves the lock taken for good, and the caller then stops instead of waiting.
    """
    while True:
        while not lock.acquire(timeout=1.0):
            if check is not None:
                check()
        try:
            j = counter.value
            counter.value = j + 1
        finally:
            lock.release()
        if j >= len(indices):
            return
        yield indices[j]


def _fork_worker(spec: CampaignSpec, indices, counter, lock, conn, parent: int) -> None:
    # Ctrl-C reaches the whole process group: the parent alone decides, and stops us.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the CLI's inherited handler
    _die_with_parent(parent)
    # The parent set its OpenBLAS to one thread before forking us and we inherit it:
    # setting it again (a scan of /proc/self/maps, a dlopen per library) cost ~1.5 ms
    # before our first run. The variables still cover a library loaded from here on.
    _limit_threads(blas=False)
    buffers = worker_buffers(spec)
    for i in _claims(indices, counter, lock):
        conn.send(execute_run(spec, i, buffers=buffers))
    conn.send(None)
    conn.close()


def _fork_pool(ctx, spec: CampaignSpec, indices: list[int], workers: int) -> Iterator[dict]:
    """This process and ``workers - 1`` children forked from it take runs one at a time.

    Forked after the parent imported what a run needs, a child starts in milliseconds
    with every module and compiled kernel loaded. One run per claim keeps both cores
    busy to the end (chunks of runs of uneven length left one core idle in the last
    chunk), and the parent flies runs too instead of waiting for results: its share
    needs no start-up and its rows no pipe. A child's rows come back over a pipe as
    they finish (a pickled row is ~1 kB, a few microseconds).
    """
    counter = ctx.RawValue("q", 0)
    lock = ctx.Lock()
    procs, conns = [], []
    # This process is a worker too: one BLAS thread while the pool runs, as the others.
    blas = set_blas_threads(1)
    try:
        for _ in range(workers - 1):
            receive, send = ctx.Pipe(duplex=False)
            proc = ctx.Process(
                target=_fork_worker,
                args=(spec, indices, counter, lock, send, os.getpid()),
                daemon=True,
            )
            proc.start()
            send.close()
            procs.append(proc)
            conns.append(receive)

        def died(proc) -> PoolError:
            return PoolError(
                f"a campaign worker (pid {proc.pid}) terminated abruptly (exit code "
                f"{proc.exitcode}); its runs are not stored, run again to resume"
            )

        def check() -> None:
            for proc in procs:
                if proc.exitcode not in (None, 0):
                    raise died(proc)

        def drain(block: bool) -> Iterator[dict]:
            for conn in wait_ready(conns, timeout=None if block else 0):
                try:
                    row = conn.recv()
                except EOFError:
                    proc = procs[conns_all.index(conn)]
                    proc.join(1.0)
                    raise died(proc) from None
                if row is None:
                    conns.remove(conn)
                    conn.close()
                else:
                    yield row

        conns_all = list(conns)
        buffers = worker_buffers(spec)
        for i in _claims(indices, counter, lock, check):
            yield execute_run(spec, i, buffers=buffers)
            yield from drain(block=False)
        while conns:
            yield from drain(block=True)
    finally:
        # Normal end: the children have exited or are about to. Interrupted (Ctrl-C,
        # SIGTERM, a consumer that stops early, a dead sibling): their runs in flight
        # are not stored anyway, so stop them now.
        for conn in conns:
            conn.close()
        for proc in procs:
            proc.join(0.5)
            if proc.is_alive():
                proc.terminate()
                proc.join(5.0)
            if proc.is_alive():
                proc.kill()
                proc.join()
        restore_blas_threads(blas)


def _server_pool(ctx, spec: CampaignSpec, indices: list[int], workers: int) -> Iterator[dict]:
    """``ProcessPoolExecutor`` on the fork server, runs sent in chunks."""
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    chunks = _chunks(indices, chunk_size(len(indices), workers))
    window = 4 * workers
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init)
    try:
        pending = set()
        todo = iter(chunks)
        for chunk in todo:
            pending.add(pool.submit(run_chunk, spec, chunk))
            if len(pending) >= window:
                break
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                yield from fut.result()
                nxt = next(todo, None)
                if nxt is not None:
                    pending.add(pool.submit(run_chunk, spec, nxt))
    except BaseException:
        # Interrupted (Ctrl-C, SIGTERM, a consumer that stops early): the chunks in
        # flight are not stored anyway, so stop the workers now instead of letting
        # them finish (and the queued chunks with them).
        _terminate_workers(pool)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _terminate_workers(pool) -> None:
    processes = getattr(pool, "_processes", None) or {}
    for proc in list(processes.values()):
        if proc.is_alive():
            proc.terminate()


def _ray_chunk(spec: CampaignSpec, indices: list[int]) -> list[dict]:
    _limit_threads()
    return run_chunk(spec, indices)


def run_ray(
    spec: CampaignSpec,
    indices: Sequence[int],
    address: str | None = "auto",
    *,
    chunk: int | None = None,
    num_cpus: int | None = None,
) -> Iterator[dict]:
    """Ray tasks, one per chunk of runs, streamed back with ``ray.wait``.

    ``address``: ``"auto"`` (a running cluster, e.g. after ``ray start --head``),
    ``"ray://host:10001"`` or ``host:port``; ``"local"`` starts a private local
    instance; ``None`` uses the instance this process already initialised. The
    worker nodes need ``flightvf`` importable (``pip install flightvf`` there).
    If this call started Ray, it shuts it down at the end.
    """
    try:
        import ray
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise RuntimeError("the Ray backend needs ray: pip install 'flightvf[ray]'") from exc

    indices = list(indices)
    started = False
    if not ray.is_initialized():
        if address == "local" or address is None:
            ray.init(num_cpus=num_cpus, log_to_driver=False)
        else:
            check_ray_address(address)
            try:
                ray.init(address=address, log_to_driver=False)
            except ConnectionError as exc:
                first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                raise BackendError(f"--ray-address {address}: {first}") from None
        started = True
    try:
        if not indices:
            return
        cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        remote = ray.remote(num_cpus=1, max_retries=2)(_ray_chunk)
        spec_ref = ray.put(spec)
        chunks = _chunks(indices, chunk or chunk_size(len(indices), cpus))
        window = 4 * cpus
        todo = iter(chunks)
        pending = [remote.remote(spec_ref, c) for c in itertools.islice(todo, window)]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                yield from ray.get(ref)
                nxt = next(todo, None)
                if nxt is not None:
                    pending.append(remote.remote(spec_ref, nxt))
    finally:
        if started:
            ray.shutdown()


def run_backend(
    spec: CampaignSpec,
    indices: Sequence[int],
    *,
    backend: str = "local",
    workers: int | None = None,
    ray_address: str | None = None,
) -> Iterator[dict]:
    """Dispatch on ``backend`` in {"local", "serial", "ray"}."""
    check_workers(workers)
    if backend == "ray":
        return run_ray(spec, indices, ray_address)
    if backend == "serial":
        return run_serial(spec, indices)
    if backend == "local":
        return run_local(spec, indices, workers)
    raise ValueError(f"unknown backend {backend!r} (local, serial, ray)")
