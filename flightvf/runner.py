"""Kinematic runner: the single integrator ṗ = F(p, t) (1) integrated by fixed-step RK4.

``integrate`` is generic (any f(t, p) -> velocity, any dimension; the multi-robot
runs use it on the stacked configuration). ``run_kinematic`` flies a
:class:`~flightvf.scenario.Scenario` with the safe field or the baseline, logs the
field terms at every step and computes the safety and smoothness figures of the
paper's simulations:

=====================  ===================================================================
metric                 definition
=====================  ===================================================================
min_true_distance      min over steps of the signed distance to the *true* geometry (m)
min_sample_distance    min over steps of the distance to the nearest surface sample (m)
min_B                  min over steps of B = D^h − λ²/2 (13) on the samples (m²)
time_below_lambda      Σ dt over steps whose true distance is < λ (s)
max_dFdt               max over steps of ‖F(p_{k+1}, t_{k+1}) − F(p_k, t_k)‖ / dt (m/s²)
path_error_last10s     mean distance to the curve ‖p − c(s*, t)‖ over the last 10 s (m)
path_error_last10s_max max of the same (m)
collisions             number of entries into the obstacle (true distance < 0)
=====================  ===================================================================

‖dF/dt‖ is the total derivative of the field along the trajectory, i.e. the
acceleration the single integrator would ask of a real vehicle: it is what the
paper plots to show the baseline's non-smoothness.
"""

from __future__ import annotations

import math
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from flightvf import field_kernel, run_kernel
from flightvf.geometry import sample_obstacles_many, true_distance_along
from flightvf.safe_field import METHODS
from flightvf.scenario import Scenario
from flightvf.trace import SCALARS as _SCALARS
from flightvf.trace import VECTORS as _VECTORS
from flightvf.trace import compute_metrics

__all__ = ["rk4_step", "integrate", "run_kinematic", "RunBuffers", "RunResult", "compute_metrics"]

Field = Callable[[float, np.ndarray], np.ndarray]
ObstacleSource = Callable[[float, np.ndarray], tuple[np.ndarray, np.ndarray]]


def rk4_step(f: Field, t: float, p: np.ndarray, dt: float, k1: np.ndarray | None = None):
    """One classical Runge–Kutta step of ṗ = f(t, p); ``k1`` = f(t, p) if already known."""
    if k1 is None:
        k1 = f(t, p)
    h2 = 0.5 * dt
    k2 = f(t + h2, p + h2 * k1)
    k3 = f(t + h2, p + h2 * k2)
    k4 = f(t + dt, p + dt * k3)
    return p + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _step_count(t0: float, t1: float, dt: float) -> int:
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be > 0, got {dt}")
    if not (math.isfinite(t0) and math.isfinite(t1) and t1 >= t0):
        raise ValueError(f"need finite t1 >= t0, got t0={t0}, t1={t1}")
    return int(round((t1 - t0) / dt))


def integrate(
    f: Field,
    p0,
    t0: float,
    t1: float,
    dt: float,
    callback: Callable[[float, np.ndarray], bool | None] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Integrate ṗ = f(t, p) from (t0, p0) to t1 with fixed-step RK4.

    The step count is round((t1 − t0)/dt); times are t0 + k·dt. ``callback(t, p)``
    runs after every step with the new state; if it returns True the run stops there.
    Returns (t (K+1,), P (K+1, n)).
    """
    K = _step_count(t0, t1, dt)
    p = np.array(p0, dtype=float).reshape(-1)
    ts = t0 + dt * np.arange(K + 1)
    P = np.empty((K + 1, p.size))
    P[0] = p
    for k in range(K):
        p = rk4_step(f, ts[k], p, dt)
        if not np.all(np.isfinite(p)):
            raise FloatingPointError(f"non-finite state at t={ts[k + 1]:.6g}: {p}")
        P[k + 1] = p
        if callback is not None and callback(ts[k + 1], p):
            return ts[: k + 2], P[: k + 2]
    return ts, P


@dataclass
class RunResult:
    """Time series (one row per step, K + 1 rows) and metrics of one kinematic run."""

    scenario: str
    method: str
    dt: float
    t: np.ndarray
    p: np.ndarray
    F: np.ndarray
    series: dict[str, np.ndarray]
    metrics: dict[str, float]
    lam: float
    wall_time: float = 0.0
    cpu_time: float = 0.0
    evaluations: int = 0
    extra: dict = field(default_factory=dict)

    def __getattr__(self, name: str):
        # B, Theta, D_h, true_distance, ... read as attributes.
        series = self.__dict__.get("series", {})
        if name in series:
            return series[name]
        raise AttributeError(name)

    @property
    def dFdt(self) -> np.ndarray:
        """‖ΔF‖/dt between consecutive steps (K,), the field's total derivative."""
        return np.linalg.norm(np.diff(self.F, axis=0), axis=1) / self.dt


# Obstacle samples held per block of steps: about this many floats (points and velocities).
_BLOCK_FLOATS = 400_000


class RunBuffers:
    """Block arrays handed from run to run by a caller that flies run after run (a
    campaign worker): fresh arrays cost page faults on every run, a few ms of a ~15 ms
    run. Owned by that caller and given to :func:`run_kinematic` (``buffers=``); a run
    without it allocates its own. At most ``kept`` arrays are held between runs.
    """

    def __init__(self, kept: int = 8) -> None:
        self.kept = kept
        self._free: list[np.ndarray] = []

    def __len__(self) -> int:
        return len(self._free)

    def take(self, size: int) -> np.ndarray:
        """A flat float array of at least ``size``: a held one, or a new one."""
        for i, a in enumerate(self._free):
            if a.size >= size:
                return self._free.pop(i)
        return np.empty(size)

    def give(self, arrays: list[np.ndarray]) -> None:
        """Arrays a run no longer reads, for the next; the newest ``kept`` are held."""
        self._free.extend(arrays)
        del self._free[: -self.kept or None]


def _take(buffers: RunBuffers | None, size: int) -> np.ndarray:
    return np.empty(size) if buffers is None else buffers.take(size)


def _sample_into(obstacles, sizes: list[int], times: np.ndarray, pts, vel) -> None:
    """Every obstacle's samples at ``times`` into its columns of ``pts`` / ``vel``
    (T, N, n): the block arrays the exact source and the compiled run both refill."""
    a = 0
    for o, size in zip(obstacles, sizes):
        o.sample_many(times, out=(pts[:, a : a + size], vel[:, a : a + size]))
        a += size


def _exact_source(
    scenario: Scenario, dt: float, buffers: RunBuffers | None = None
) -> ObstacleSource:
    """Exact sampling, a block of steps at a time.

    RK4 step k asks for the obstacles at t_k, t_k + dt/2 (twice) and t_k + dt. The
    times are formed here with the integrator's own float arithmetic, so its requests
    hit the block exactly; sampling them in one vectorised call instead of one call a
    stage took 40 % off a kinematic campaign run. A time outside the block (another
    caller) is sampled directly. With ``buffers`` the block arrays come from there and go
    back when the source is gone.
    """
    n_floats = 2 * scenario.dimension * max(1, len(scenario.sample_obstacles(0.0)[0]))
    steps = max(1, min(256, _BLOCK_FLOATS // (3 * n_floats)))
    h2 = 0.5 * dt
    block: dict[float, int] = {}
    arrays: list[np.ndarray] = [np.empty(0), np.empty(0)]
    obstacles = scenario.obstacles
    sizes = [len(o.body_points) for o in obstacles]
    # Two pairs of block arrays, refilled in turn: a new (T, N, n) pair per block cost
    # more in page faults than the sampling itself. What a fill hands out stays valid
    # until the fill after next, and with two steps or more a block holds all of a
    # step's stages, so a step's samples span at most one fill.
    pairs = []
    flats: list[np.ndarray] = []  # taken at the first fill (a source may never fill)
    reuse = steps >= 2 and any(not o.is_static for o in obstacles)
    fills = [0]

    def fill(k0: int) -> None:
        t = dt * np.arange(k0, k0 + steps)
        # Step k's last stage t_k + dt is t_{k+1} itself in four steps of five: each
        # distinct time is sampled once (a quarter of the sampling of a campaign run).
        times = np.unique(np.concatenate([t, t + h2, t + dt]))
        if reuse and not pairs:
            shape = (3 * steps, sum(sizes), obstacles[0].n)
            size = math.prod(shape)
            flats.extend(_take(buffers, size) for _ in range(4))
            views = [a[:size].reshape(shape) for a in flats]
            pairs.extend([(views[0], views[1]), (views[2], views[3])])
        if pairs:
            P, V = pairs[fills[0] % 2]
            fills[0] += 1
            pts, vel = P[: len(times)], V[: len(times)]
            _sample_into(obstacles, sizes, times, pts, vel)
        else:
            pts, vel = sample_obstacles_many(obstacles, times)
            if pts.flags.writeable:  # shared with the field, as a static obstacle's are
                pts.setflags(write=False)
                vel.setflags(write=False)
        arrays[:] = [pts, vel]
        block.clear()
        block.update((float(x), j) for j, x in enumerate(times))

    def source(t: float, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        j = block.get(t)
        if j is None and scenario.obstacles and math.isfinite(t) and t >= 0.0:
            fill(max(0, int(t // dt) - 1))
            j = block.get(t)
        if j is None:
            return scenario.sample_obstacles(t)
        return arrays[0][j], arrays[1][j]

    if reuse and buffers is not None:
        weakref.finalize(source, buffers.give, flats)
    return source


class _CompiledPlan:
    """What :func:`_fly_compiled` hands the compiled step (`flightvf.run_kernel`) for one run:
    the curve's kernel data, M, the gains, and the arrays the steps' terms go into."""

    def __init__(self, data: tuple, M: np.ndarray, prm: np.ndarray, reverse: bool, n: int, K: int):
        self.data, self.M, self.prm, self.reverse = data, M, prm, bool(reverse)
        self.sc = np.empty((K + 1, len(field_kernel.SCALARS)))
        self.vec = np.empty((K + 1, len(field_kernel.VECTORS), n))
        self.work = np.empty((4, len(field_kernel.VECTORS), n))
        self.work_sc = np.empty(len(field_kernel.SCALARS))

    def series(self, P: np.ndarray, Fs: np.ndarray, scal: dict, vecs: dict) -> None:
        """The logged columns, as the Python loop fills them from each step's FieldTerms."""
        Fs[:] = self.vec[:, 0]
        for name, col in scal.items():
            col[:] = self.sc[:, field_kernel.SCALARS.index(name)]
        for name, col in vecs.items():
            if name == "witness_obstacle":  # o*^h = p − ∇D^h, as terms_from_kernel
                col[:] = P - self.vec[:, field_kernel.VECTORS.index("grad_D_h")]
            else:
                col[:] = self.vec[:, field_kernel.VECTORS.index(name)]


def _compiled_plan(scenario: Scenario, method: str, params, n: int, K: int) -> _CompiledPlan | None:
    """The compiled step's inputs if this run is its case, else None (the Python loop).

    Its case is the one `safe_field` sends to the compiled kernel at every stage: the safe
    field, a curve the kernel knows, and obstacle samples (N ≥ 1, n) from the exact source.
    """
    if not (method == "safe" and run_kernel.AVAILABLE and scenario.obstacles):
        return None
    obstacles = scenario.obstacles
    if any(o.n != n for o in obstacles) or not sum(len(o.body_points) for o in obstacles):
        return None
    curve = scenario.curve
    data = field_kernel.curve_kernel_data(curve) if curve.n == n else None
    if data is None:
        return None
    M = field_kernel.skew_matrix(params, n)
    return _CompiledPlan(data, M, field_kernel.params_vector(params), scenario.reverse, n, K)


def _fly_compiled(
    plan: _CompiledPlan,
    scenario: Scenario,
    F: Field,
    p: np.ndarray,
    ts: np.ndarray,
    dt: float,
    P: np.ndarray,
    state: dict,
    buffers: RunBuffers | None = None,
) -> int:
    """The run's steps through the compiled step, a block of steps per call; returns the
    field evaluations.

    Each block's stage times are sampled at once, as :func:`_exact_source` samples them
    (a time's samples do not depend on the other times of the call), and the block's
    steps run in one compiled call that reads their stages' rows. A stage point that is
    not finite is left to the Python loop's :func:`rk4_step` (``F``), which raises as it
    always did.
    """
    K = len(ts) - 1
    h2 = 0.5 * dt
    obstacles = scenario.obstacles
    sizes = [len(o.body_points) for o in obstacles]
    N, n = sum(sizes), P.shape[1]
    steps = max(1, min(256, _BLOCK_FLOATS // (3 * 2 * n * N)))
    shape = (3 * steps, N, n)
    size = math.prod(shape)
    flats = [_take(buffers, size), _take(buffers, size)]
    pts_all, vel_all = (a[:size].reshape(shape) for a in flats)
    P[0] = p
    s_prev = math.nan
    s_col = field_kernel.SCALARS.index("s_star")
    try:
        for k0 in range(0, K + 1, steps):
            k1 = min(k0 + steps, K + 1)
            t = ts[k0:k1]
            stages = (t, t + h2, t + dt)
            times = np.unique(np.concatenate(stages))
            pts, vel = pts_all[: len(times)], vel_all[: len(times)]
            _sample_into(obstacles, sizes, times, pts, vel)
            index = [np.searchsorted(times, x) for x in stages]  # exact: each x is in times
            k = k0
            while k < k1:
                status, k, s_prev = run_kernel.block(
                    k, k1, ts, dt, plan.data, s_prev, pts, vel,
                    tuple(i[k - k0 :] for i in index), plan.M, plan.prm, plan.reverse,
                    plan.sc, plan.vec, P, plan.work, plan.work_sc,
                )  # fmt: skip
                if status == run_kernel.OK:
                    break
                if status == run_kernel.BAD_F:
                    raise FloatingPointError(
                        f"safe field not finite at t={ts[k]:.6g}, p={P[k]}: {plan.vec[k, 0]}"
                    )
                if status == run_kernel.BAD_STATE:
                    raise FloatingPointError(f"non-finite state at t={ts[k + 1]:.6g}: {P[k + 1]}")
                field_kernel._raise_status(status)
                # BAD_STAGE: this step the Python way, with the s* of its first stage
                s_prev = float(plan.sc[k, s_col])
                state["s"] = s_prev
                q = rk4_step(F, ts[k], P[k].copy(), dt, k1=plan.vec[k, 0].copy())
                if not np.all(np.isfinite(q)):
                    raise FloatingPointError(f"non-finite state at t={ts[k + 1]:.6g}: {q}")
                P[k + 1] = q
                k += 1
            s_prev = float(s_prev)
    finally:
        if buffers is not None:
            buffers.give(flats)
    return 4 * K + 1


def run_kinematic(
    scenario: Scenario,
    method: str = "safe",
    dt: float = 0.005,
    duration: float | None = None,
    obstacle_source: ObstacleSource | None = None,
    *,
    start=None,
    params=None,
    buffers: RunBuffers | None = None,
) -> RunResult:
    """Fly ``scenario`` as a single integrator ṗ = F(p, t) with RK4 at step ``dt``.

    ``method`` is a key of :data:`flightvf.safe_field.METHODS` ("safe", "baseline").
    ``obstacle_source(t, p) -> (points, velocities)`` replaces the exact obstacle
    samples (e.g. by a tracker's estimate); the safety figures are always measured
    against the scenario's true geometry. ``start`` and ``params`` override the
    scenario's. Four field evaluations per step; the terms of stage 1 are logged.
    ``buffers`` (:class:`RunBuffers`) lends the obstacle sample blocks of earlier runs
    (same results, fewer page faults).
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    field_fn = METHODS[method]
    duration = scenario.duration if duration is None else float(duration)
    K = _step_count(0.0, duration, dt)
    params = scenario.params if params is None else params
    exact = obstacle_source is None
    source = _exact_source(scenario, dt, buffers) if exact else obstacle_source
    curve, reverse = scenario.curve, scenario.reverse
    p = np.array(scenario.start if start is None else start, dtype=float).reshape(-1)
    if p.size != scenario.dimension:
        raise ValueError(f"start has {p.size} coordinates, scenario is {scenario.dimension}-D")
    n = p.size
    state = {"s": None}

    def F(t: float, q: np.ndarray) -> np.ndarray:
        pts, vel = source(t, q)
        return field_fn(q, t, curve, pts, vel, params, reverse=reverse, s_prev=state["s"])

    def terms(t: float, q: np.ndarray):
        pts, vel = source(t, q)
        ft = field_fn(q, t, curve, pts, vel, params, reverse=reverse, s_prev=state["s"], terms=True)
        state["s"] = ft.s_star
        return ft

    ts = dt * np.arange(K + 1)
    P = np.empty((K + 1, n))
    Fs = np.empty((K + 1, n))
    scal = {k: np.full(K + 1, np.nan) for k in _SCALARS}
    vecs = {k: np.full((K + 1, n), np.nan) for k in _VECTORS}
    true_d = np.empty(K + 1)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    plan = _compiled_plan(scenario, method, params, n, K) if obstacle_source is None else None
    if plan is not None:
        evaluations = _fly_compiled(plan, scenario, F, p, ts, dt, P, state, buffers)
        plan.series(P, Fs, scal, vecs)
        true_d[:] = true_distance_along(scenario.obstacles, P, ts)
    else:
        evaluations = 0
        for k in range(K + 1):
            t = ts[k]
            ft = terms(t, p)
            evaluations += 1
            if not np.all(np.isfinite(ft.F)):
                raise FloatingPointError(f"{method} field not finite at t={t:.6g}, p={p}: {ft.F}")
            P[k], Fs[k] = p, ft.F
            for name in _SCALARS:
                v = getattr(ft, name, None)
                if v is not None:
                    scal[name][k] = v
            for name in _VECTORS:
                v = getattr(ft, name, None)
                if v is not None:
                    vecs[name][k] = v
            true_d[k] = scenario.true_distance(p, t)
            if k == K:
                break
            p = rk4_step(F, t, p, dt, k1=ft.F)
            evaluations += 3
            if not np.all(np.isfinite(p)):
                raise FloatingPointError(f"non-finite state at t={ts[k + 1]:.6g}: {p}")
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    series = {**scal, **vecs, "true_distance": true_d}
    metrics = compute_metrics(
        ts, P, Fs, true_d, scal["B"], scal["curve_distance"], params.lam, D_O=scal["D_O"]
    )
    return RunResult(
        scenario=scenario.name,
        method=method,
        dt=dt,
        t=ts,
        p=P,
        F=Fs,
        series=series,
        metrics=metrics,
        lam=params.lam,
        wall_time=wall,
        cpu_time=cpu,
        evaluations=evaluations,
    )
