"""Closed parametric curves c(s, t) in Rⁿ, s ∈ [0, 2π) (spec §1).

A curve provides its value and the derivatives the curve field needs:

* ``c_s = ∂c/∂s`` (the tangent), ``c_ss = ∂²c/∂s²`` (for the Newton
  refinement of the witness parameter and for ṡ*),
* ``c_t = ∂c/∂t`` and ``c_st = ∂²c/∂s∂t`` (for the feed-forward Φ_T of a
  moving curve).

Every method takes ``s`` as a float (returns ``(n,)``) or an array ``(K,)``
(returns ``(K, n)``), and a float time ``t``. Subclasses implement the array
versions ``_value``, ``_c_s``, ... on ``(K,)`` arrays; anything they do not
implement is obtained from ``_value`` by accurate finite differences (fourth
order central stencils, see :class:`Curve`). The curves are periodic in s
with period 2π.

The library: :class:`Circle`, :class:`Ellipse`, :class:`FigureEight`,
:class:`PeriodicSpline` (closed cubic spline through waypoints),
:class:`FunctionCurve` (any user function vectorised over s), and the
paper's three curves :func:`paper_2d_static_curve`,
:func:`paper_2d_dynamic_curve`, :func:`paper_3d_dynamic_curve`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

__all__ = [
    "Curve",
    "Circle",
    "Ellipse",
    "FigureEight",
    "PeriodicSpline",
    "FunctionCurve",
    "Paper2DDynamicCurve",
    "Paper3DDynamicCurve",
    "paper_2d_static_curve",
    "paper_2d_dynamic_curve",
    "paper_3d_dynamic_curve",
]

TWO_PI = 2.0 * np.pi

# Finite-difference steps, chosen so that truncation (∝ δ⁴) and round-off
# (∝ ε/δ for first and ε/δ² for second derivatives) balance near 1e-11.
_FD_STEP_1 = 1e-3
_FD_STEP_2 = 3e-3
_FD_STEP_T = 1e-3


class Curve:
    """Protocol and base class of a closed curve c(s, t): [0, 2π) × R → Rⁿ.

    Attributes
    ----------
    n : int
        Dimension of the space.
    static : bool
        True if c does not depend on t (then c_t = c_st = 0 and cached
        coarse samples stay valid for every t).
    coarse_samples : int
        Number K of samples of the global witness search (spec §1.1); it must
        be large enough that the nearest sample lies in the basin of the
        nearest point (a few samples per bend of the curve).

    A subclass implements ``_value(s (K,), t) -> (K, n)`` and, where it can,
    the analytic ``_c_s``, ``_c_ss``, ``_c_t``, ``_c_st`` (same signature).
    Optional speed hooks: ``_jet`` (c, c_s, c_ss sharing work), ``_jet1`` (one
    float s -> (3, n) rows c, c_s, c_ss: the Newton loop of the control
    path), ``_tjet1`` (c_t, c_st at one s) and ``_value_grid`` (values on the
    fixed coarse grid, may cache the s-only parts).

    Derivatives not implemented by a subclass come from fourth-order central
    differences of ``_value``: f' ≈ (−f(s+2δ) + 8f(s+δ) − 8f(s−δ) + f(s−2δ))/(12δ)
    and f'' ≈ (−f(s+2δ) + 16f(s+δ) − 30f(s) + 16f(s−δ) − f(s−2δ))/(12δ²).
    """

    n: int = 2
    static: bool = False
    coarse_samples: int = 64

    # -- subclass interface: s is a float64 array (K,), returns (K, n) -------------
    def _value(self, s: np.ndarray, t: float) -> np.ndarray:
        raise NotImplementedError

    def _c_s(self, s: np.ndarray, t: float) -> np.ndarray:
        d = _FD_STEP_1
        f = self._value
        return (-f(s + 2 * d, t) + 8 * f(s + d, t) - 8 * f(s - d, t) + f(s - 2 * d, t)) / (12 * d)

    def _c_ss(self, s: np.ndarray, t: float) -> np.ndarray:
        d = _FD_STEP_2
        f = self._value
        return (
            -f(s + 2 * d, t) + 16 * f(s + d, t) - 30 * f(s, t) + 16 * f(s - d, t) - f(s - 2 * d, t)
        ) / (12 * d * d)

    def _c_t(self, s: np.ndarray, t: float) -> np.ndarray:
        if self.static:
            return np.zeros((s.shape[0], self.n))
        d = _FD_STEP_T
        f = self._value
        return (-f(s, t + 2 * d) + 8 * f(s, t + d) - 8 * f(s, t - d) + f(s, t - 2 * d)) / (12 * d)

    def _c_st(self, s: np.ndarray, t: float) -> np.ndarray:
        if self.static:
            return np.zeros((s.shape[0], self.n))
        d = _FD_STEP_T
        g = self._c_s
        return (-g(s, t + 2 * d) + 8 * g(s, t + d) - 8 * g(s, t - d) + g(s, t - 2 * d)) / (12 * d)

    def _jet(self, s: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(c, c_s, c_ss) at once; subclasses may share work between them."""
        return self._value(s, t), self._c_s(s, t), self._c_ss(s, t)

    def _value_grid(self, s: np.ndarray, t: float) -> np.ndarray:
        """c(s_k, t) on the fixed coarse grid s (same array every call); may cache s-only parts."""
        return self._value(s, t)

    def _jet1(self, s: float, t: float) -> np.ndarray:
        """Rows (c, c_s, c_ss) at one float s, as one (3, n) array: the control-loop fast path."""
        return np.stack(self._jet(np.array([s]), t))[:, 0, :]

    def _tjet1(self, s: float, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(c_t, c_st) at one float s, each (n,)."""
        if self.static:
            z = np.zeros(self.n)
            return z, z
        a = np.array([s])
        return self._c_t(a, t)[0], self._c_st(a, t)[0]

    # -- public interface --------------------------------------------------------
    def value(self, s, t: float = 0.0) -> np.ndarray:
        """c(s, t)."""
        return self._call(self._value, s, t)

    def c_s(self, s, t: float = 0.0) -> np.ndarray:
        """∂c/∂s (s, t), the (unnormalised) tangent."""
        return self._call(self._c_s, s, t)

    def c_ss(self, s, t: float = 0.0) -> np.ndarray:
        """∂²c/∂s² (s, t)."""
        return self._call(self._c_ss, s, t)

    def c_t(self, s, t: float = 0.0) -> np.ndarray:
        """∂c/∂t (s, t), the velocity of the material point s."""
        return self._call(self._c_t, s, t)

    def c_st(self, s, t: float = 0.0) -> np.ndarray:
        """∂²c/∂s∂t (s, t)."""
        return self._call(self._c_st, s, t)

    def jet(self, s, t: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(c, c_s, c_ss) at (s, t), shapes as for :meth:`value`."""
        s_arr = np.asarray(s, dtype=float)
        out = self._jet(np.atleast_1d(s_arr).ravel(), float(t))
        if s_arr.ndim == 0:
            return out[0][0], out[1][0], out[2][0]
        return out

    def _call(self, fn, s, t) -> np.ndarray:
        s_arr = np.asarray(s, dtype=float)
        if s_arr.ndim == 0:
            return fn(s_arr.reshape(1), float(t))[0]
        return fn(s_arr.ravel(), float(t)).reshape(s_arr.shape + (self.n,))

    def sample(self, K: int | None = None, t: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """K equally spaced parameters s_k and the points c(s_k, t) (for plots)."""
        K = self.coarse_samples if K is None else int(K)
        s = np.linspace(0.0, TWO_PI, K, endpoint=False)
        return s, self._value(s, float(t))


def _plane_basis(n: int, basis) -> tuple[np.ndarray, np.ndarray]:
    if basis is None:
        e1 = np.zeros(n)
        e2 = np.zeros(n)
        e1[0] = 1.0
        e2[1] = 1.0
        return e1, e2
    B = np.asarray(basis, dtype=float)
    if B.shape != (2, n):
        raise ValueError(f"basis must have shape (2, {n}), got {B.shape}")
    e1 = B[0] / np.linalg.norm(B[0])
    e2 = B[1] - (B[1] @ e1) * e1
    norm2 = np.linalg.norm(e2)
    if norm2 < 1e-12:
        raise ValueError("basis vectors must be linearly independent")
    return e1, e2 / norm2


class Ellipse(Curve):
    """c(s) = center + a·cos(s)·e1 + b·sin(s)·e2 (static).

    ``center`` fixes the dimension n ≥ 2; ``basis`` (2, n) spans the plane of
    the ellipse (default: the first two axes). Increasing s runs
    counter-clockwise from e1 to e2.
    """

    static = True

    def __init__(self, a: float = 1.0, b: float = 1.0, center=(0.0, 0.0), basis=None):
        self.center = np.asarray(center, dtype=float).ravel()
        self.n = self.center.shape[0]
        if self.n < 2:
            raise ValueError("center must have at least 2 coordinates")
        if not (np.isfinite(a) and np.isfinite(b) and a > 0 and b > 0):
            raise ValueError(f"semi-axes must be finite and > 0, got a={a}, b={b}")
        self.a = float(a)
        self.b = float(b)
        self.e1, self.e2 = _plane_basis(self.n, basis)
        self._A = self.a * self.e1
        self._B = self.b * self.e2

    def _value(self, s, t):
        return self.center + np.outer(np.cos(s), self._A) + np.outer(np.sin(s), self._B)

    def _c_s(self, s, t):
        return np.outer(-np.sin(s), self._A) + np.outer(np.cos(s), self._B)

    def _c_ss(self, s, t):
        return np.outer(-np.cos(s), self._A) - np.outer(np.sin(s), self._B)

    def _c_t(self, s, t):
        return np.zeros((s.shape[0], self.n))

    _c_st = _c_t

    def _jet(self, s, t):
        cs, sn = np.cos(s), np.sin(s)
        u = np.outer(cs, self._A) + np.outer(sn, self._B)
        return self.center + u, np.outer(-sn, self._A) + np.outer(cs, self._B), -u

    def _jet1(self, s, t):
        cs, sn = math.cos(s), math.sin(s)
        out = np.empty((3, self.n))
        np.multiply(cs, self._A, out=out[2])
        out[2] += sn * self._B  # u = cos s·a·e1 + sin s·b·e2
        np.add(self.center, out[2], out=out[0])
        np.multiply(cs, self._B, out=out[1])
        out[1] -= sn * self._A
        np.negative(out[2], out=out[2])
        return out


class Circle(Ellipse):
    """c(s) = center + radius·(cos s·e1 + sin s·e2) (static), counter-clockwise."""

    def __init__(self, radius: float = 1.0, center=(0.0, 0.0), basis=None):
        super().__init__(radius, radius, center, basis)
        self.radius = float(radius)


class FigureEight(Curve):
    """Lemniscate of Gerono c(s) = center + a·sin(s)·e1 + b·sin(s)·cos(s)·e2 (static).

    Regular (c_s ≠ 0) everywhere; it crosses itself at ``center`` (s = 0, π),
    where the witness point is ambiguous between the two branches.
    """

    static = True
    coarse_samples = 96

    def __init__(self, a: float = 1.0, b: float = 1.0, center=(0.0, 0.0), basis=None):
        self.center = np.asarray(center, dtype=float).ravel()
        self.n = self.center.shape[0]
        if not (np.isfinite(a) and np.isfinite(b) and a > 0 and b > 0):
            raise ValueError(f"a and b must be finite and > 0, got a={a}, b={b}")
        self.a, self.b = float(a), float(b)
        self.e1, self.e2 = _plane_basis(self.n, basis)
        self._A = self.a * self.e1
        self._B = 0.5 * self.b * self.e2  # b·sin s·cos s = (b/2)·sin 2s

    def _value(self, s, t):
        return self.center + np.outer(np.sin(s), self._A) + np.outer(np.sin(2 * s), self._B)

    def _c_s(self, s, t):
        return np.outer(np.cos(s), self._A) + np.outer(2 * np.cos(2 * s), self._B)

    def _c_ss(self, s, t):
        return np.outer(-np.sin(s), self._A) + np.outer(-4 * np.sin(2 * s), self._B)

    def _c_t(self, s, t):
        return np.zeros((s.shape[0], self.n))

    _c_st = _c_t


class PeriodicSpline(Curve):
    """Closed C² cubic spline through waypoints (static).

    The waypoints (W, n), W ≥ 3, are joined in order and the last back to the
    first. The parameter is the cumulative chord length rescaled to [0, 2π)
    (so the speed ‖c_s‖ is nearly uniform), and the spline is periodic
    (scipy ``CubicSpline(bc_type="periodic")``), so c, c_s, c_ss are continuous
    across s = 0.
    """

    static = True

    def __init__(self, waypoints):
        from scipy.interpolate import CubicSpline

        W = np.asarray(waypoints, dtype=float)
        if W.ndim != 2 or W.shape[0] < 3 or W.shape[1] < 2:
            raise ValueError(f"waypoints must be (W >= 3, n >= 2), got shape {W.shape}")
        if not np.all(np.isfinite(W)):
            raise ValueError("waypoints must be finite")
        closed = np.vstack([W, W[:1]])
        chords = np.linalg.norm(np.diff(closed, axis=0), axis=1)
        if np.any(chords <= 1e-12):
            raise ValueError("consecutive waypoints must be distinct")
        u = np.concatenate([[0.0], np.cumsum(chords)])
        u *= TWO_PI / u[-1]
        self.waypoints = W
        self.n = W.shape[1]
        self.knots = u
        self._spline = CubicSpline(u, closed, bc_type="periodic", axis=0)
        self._d1 = self._spline.derivative(1)
        self._d2 = self._spline.derivative(2)
        self.coarse_samples = max(64, 16 * W.shape[0])

    def _value(self, s, t):
        return self._spline(np.mod(s, TWO_PI))

    def _c_s(self, s, t):
        return self._d1(np.mod(s, TWO_PI))

    def _c_ss(self, s, t):
        return self._d2(np.mod(s, TWO_PI))

    def _c_t(self, s, t):
        return np.zeros((s.shape[0], self.n))

    _c_st = _c_t


class FunctionCurve(Curve):
    """Any user curve ``f(s, t) -> (K, n)``, vectorised over the array s (K,).

    Derivatives given as functions of the same signature are used; missing
    ones come from fourth-order central differences (see :class:`Curve`),
    accurate to about 1e-10 for smooth curves of unit scale. Pass
    ``static=True`` if f does not depend on t.
    """

    def __init__(
        self,
        f: Callable[[np.ndarray, float], np.ndarray],
        n: int | None = None,
        *,
        c_s: Callable | None = None,
        c_ss: Callable | None = None,
        c_t: Callable | None = None,
        c_st: Callable | None = None,
        static: bool = False,
        coarse_samples: int = 128,
    ):
        probe = np.asarray(f(np.array([0.0, 1.0, 2.0]), 0.0), dtype=float)
        if probe.ndim != 2 or probe.shape[0] != 3:
            raise ValueError(
                f"f(s, t) must be vectorised over s: f(s (K,), t) -> (K, n), got {probe.shape}"
            )
        if n is not None and probe.shape[1] != n:
            raise ValueError(f"f returns dimension {probe.shape[1]}, expected n={n}")
        self.n = probe.shape[1]
        self.f = f
        self.static = bool(static)
        self.coarse_samples = int(coarse_samples)
        self._user = {"c_s": c_s, "c_ss": c_ss, "c_t": c_t, "c_st": c_st}

    def _value(self, s, t):
        return np.asarray(self.f(s, t), dtype=float).reshape(s.shape[0], self.n)

    def _wrap(name):  # noqa: N805 - small factory for the four derivative methods
        base = getattr(Curve, "_" + name)

        def method(self, s, t):
            user = self._user[name]
            if user is None:
                return base(self, s, t)
            return np.asarray(user(s, t), dtype=float).reshape(s.shape[0], self.n)

        method.__name__ = "_" + name
        return method

    _c_s = _wrap("c_s")
    _c_ss = _wrap("c_ss")
    _c_t = _wrap("c_t")
    _c_st = _wrap("c_st")
    del _wrap


class Paper2DDynamicCurve(Curve):
    """The paper's 2-D dynamic curve c(s, t) = 1.5·(cos s + cos(t/4), sin s).

    A circle of radius 1.5 whose centre oscillates along x with period 8π s.
    """

    n = 2
    static = False

    def _value(self, s, t):
        return 1.5 * np.column_stack([np.cos(s) + np.cos(t / 4), np.sin(s)])

    def _c_s(self, s, t):
        return 1.5 * np.column_stack([-np.sin(s), np.cos(s)])

    def _c_ss(self, s, t):
        return -1.5 * np.column_stack([np.cos(s), np.sin(s)])

    def _c_t(self, s, t):
        out = np.zeros((s.shape[0], 2))
        out[:, 0] = -1.5 * np.sin(t / 4) / 4
        return out

    def _c_st(self, s, t):
        return np.zeros((s.shape[0], 2))

    def _jet(self, s, t):
        cs, sn = np.cos(s), np.sin(s)
        c = np.empty((s.shape[0], 2))
        c[:, 0] = 1.5 * (cs + np.cos(t / 4))
        c[:, 1] = 1.5 * sn
        c_s = np.empty_like(c)
        c_s[:, 0] = -1.5 * sn
        c_s[:, 1] = 1.5 * cs
        c_ss = np.empty_like(c)
        c_ss[:, 0] = -1.5 * cs
        c_ss[:, 1] = -1.5 * sn
        return c, c_s, c_ss

    def _jet1(self, s, t):
        cs, sn = 1.5 * math.cos(s), 1.5 * math.sin(s)
        return np.array([[cs + 1.5 * math.cos(t / 4), sn], [-sn, cs], [-cs, -sn]])

    def _value_grid(self, s, t):
        cache = self.__dict__.get("_grid")
        if cache is None or cache[0] is not s:
            cache = (s, self._value(s, 0.0) - [1.5, 0.0])
            self.__dict__["_grid"] = cache
        C = cache[1].copy()
        C[:, 0] += 1.5 * math.cos(t / 4)
        return C

    def _tjet1(self, s, t):
        return np.array([-0.375 * math.sin(t / 4), 0.0]), np.zeros(2)


class Paper3DDynamicCurve(Curve):
    """The paper's 3-D dynamic curve c(s, t) = (cos s, sin s, ½·cos 2s·cos(t/2) + 1).

    A unit circle at height 1 whose height is modulated by a saddle that
    breathes with period 4π s.
    """

    n = 3
    static = False

    def _value(self, s, t):
        return np.column_stack([np.cos(s), np.sin(s), 0.5 * np.cos(2 * s) * np.cos(t / 2) + 1.0])

    def _c_s(self, s, t):
        return np.column_stack([-np.sin(s), np.cos(s), -np.sin(2 * s) * np.cos(t / 2)])

    def _c_ss(self, s, t):
        return np.column_stack([-np.cos(s), -np.sin(s), -2.0 * np.cos(2 * s) * np.cos(t / 2)])

    def _c_t(self, s, t):
        out = np.zeros((s.shape[0], 3))
        out[:, 2] = -0.25 * np.cos(2 * s) * np.sin(t / 2)
        return out

    def _c_st(self, s, t):
        out = np.zeros((s.shape[0], 3))
        out[:, 2] = 0.5 * np.sin(2 * s) * np.sin(t / 2)
        return out

    def _jet(self, s, t):
        cs, sn = np.cos(s), np.sin(s)
        c2, s2 = np.cos(2 * s), np.sin(2 * s)
        ct = np.cos(t / 2)
        c = np.empty((s.shape[0], 3))
        c[:, 0] = cs
        c[:, 1] = sn
        c[:, 2] = 0.5 * c2 * ct + 1.0
        c_s = np.empty_like(c)
        c_s[:, 0] = -sn
        c_s[:, 1] = cs
        c_s[:, 2] = -s2 * ct
        c_ss = np.empty_like(c)
        c_ss[:, 0] = -cs
        c_ss[:, 1] = -sn
        c_ss[:, 2] = -2.0 * c2 * ct
        return c, c_s, c_ss

    def _jet1(self, s, t):
        cs, sn = math.cos(s), math.sin(s)
        c2, s2 = math.cos(2 * s), math.sin(2 * s)
        ct = math.cos(t / 2)
        return np.array(
            [[cs, sn, 0.5 * c2 * ct + 1.0], [-sn, cs, -s2 * ct], [-cs, -sn, -2.0 * c2 * ct]]
        )

    def _value_grid(self, s, t):
        cache = self.__dict__.get("_grid")
        if cache is None or cache[0] is not s:
            cache = (s, self._value(s, 0.0), 0.5 * np.cos(2 * s))
            self.__dict__["_grid"] = cache
        C = cache[1].copy()
        C[:, 2] = cache[2] * math.cos(t / 2) + 1.0
        return C

    def _tjet1(self, s, t):
        st = math.sin(t / 2)
        return (
            np.array([0.0, 0.0, -0.25 * math.cos(2 * s) * st]),
            np.array([0.0, 0.0, 0.5 * math.sin(2 * s) * st]),
        )


def paper_2d_static_curve() -> Circle:
    """The paper's 2-D static curve, the unit circle c(s) = (cos s, sin s)."""
    return Circle(1.0, (0.0, 0.0))


def paper_2d_dynamic_curve() -> Paper2DDynamicCurve:
    """The paper's 2-D dynamic curve c(s, t) = 1.5·(cos s + cos(t/4), sin s)."""
    return Paper2DDynamicCurve()


def paper_3d_dynamic_curve() -> Paper3DDynamicCurve:
    """The paper's 3-D dynamic curve c(s, t) = (cos s, sin s, ½·cos 2s·cos(t/2) + 1)."""
    return Paper3DDynamicCurve()
