"""Curves c(s, t): analytic derivatives against finite differences, shapes, the library."""

import numpy as np
import pytest

from flightvf.curves import (
    Circle,
    Ellipse,
    FigureEight,
    FunctionCurve,
    PeriodicSpline,
    paper_2d_dynamic_curve,
    paper_2d_static_curve,
    paper_3d_dynamic_curve,
)

TWO_PI = 2 * np.pi


def _moving_curve_fn(s, t):
    """A moving, breathing closed curve in R^3 with known derivatives."""
    return np.column_stack(
        [
            (1.0 + 0.2 * np.sin(t)) * np.cos(s) + 0.1 * t,
            np.sin(s) + 0.3 * np.cos(3 * s) * np.cos(t),
            0.5 * np.sin(2 * s + t),
        ]
    )


def _curves():
    rng = np.random.default_rng(0)
    basis = np.linalg.qr(rng.normal(size=(4, 4)))[0][:, :2].T
    return [
        paper_2d_static_curve(),
        paper_2d_dynamic_curve(),
        paper_3d_dynamic_curve(),
        Circle(2.0, (0.0, 0.0, 0.0)),
        Ellipse(2.0, 0.5, (1.0, -1.0, 0.5, 2.0), basis=basis),
        FigureEight(1.5, 1.0, (0.0, 0.0)),
        PeriodicSpline([[0, 0], [2, 0], [2, 1], [1, 2], [0, 1.5]]),
        FunctionCurve(_moving_curve_fn),
    ]


def _fd(f, x, h=1e-5, **kw):
    return (f(x + h, **kw) - f(x - h, **kw)) / (2 * h)


@pytest.mark.parametrize("curve", _curves(), ids=lambda c: type(c).__name__)
def test_derivatives_match_finite_differences(curve):
    s = np.linspace(0.05, TWO_PI - 0.05, 37)
    for t in (0.0, 1.3, 7.9):
        assert np.allclose(curve.c_s(s, t), _fd(curve.value, s, t=t), atol=1e-7)
        assert np.allclose(curve.c_ss(s, t), _fd(curve.c_s, s, t=t), atol=1e-6)
        assert np.allclose(curve.c_t(s, t), _fd(lambda x: curve.value(s, x), t), atol=1e-7)
        assert np.allclose(curve.c_st(s, t), _fd(lambda x: curve.c_s(s, x), t), atol=1e-6)
        c, c_s, c_ss = curve.jet(s, t)
        assert np.allclose(c, curve.value(s, t)) and np.allclose(c_s, curve.c_s(s, t))
        assert np.allclose(c_ss, curve.c_ss(s, t))
        for k in (0, 17):
            c1, cs1, css1 = curve._jet1(float(s[k]), t)
            assert np.allclose(c1, c[k]) and np.allclose(cs1, c_s[k]) and np.allclose(css1, c_ss[k])
            ct1, cst1 = curve._tjet1(float(s[k]), t)
            assert np.allclose(ct1, curve.c_t(s[k], t)) and np.allclose(cst1, curve.c_st(s[k], t))


@pytest.mark.parametrize("curve", _curves(), ids=lambda c: type(c).__name__)
def test_shapes_and_periodicity(curve):
    n = curve.n
    assert curve.value(0.3, 1.0).shape == (n,)
    assert curve.value(np.zeros(5), 1.0).shape == (5, n)
    assert curve.c_ss(np.zeros((2, 3)), 1.0).shape == (2, 3, n)
    s = np.array([0.1, 1.0, 3.0])
    for method in (curve.value, curve.c_s, curve.c_ss):
        assert np.allclose(method(s, 0.7), method(s + TWO_PI, 0.7), atol=1e-9)
    # Regular curve: the tangent never vanishes.
    assert np.min(np.linalg.norm(curve.c_s(np.linspace(0, TWO_PI, 500), 0.4), axis=1)) > 1e-3
    if curve.static:
        assert not np.any(curve.c_t(s, 3.0)) and not np.any(curve.c_st(s, 3.0))


def test_paper_curves_formulas():
    s = np.linspace(0, TWO_PI, 11)
    t = 2.7
    assert np.allclose(paper_2d_static_curve().value(s), np.column_stack([np.cos(s), np.sin(s)]))
    assert np.allclose(
        paper_2d_dynamic_curve().value(s, t),
        1.5 * np.column_stack([np.cos(s) + np.cos(t / 4), np.sin(s)]),
    )
    assert np.allclose(
        paper_3d_dynamic_curve().value(s, t),
        np.column_stack([np.cos(s), np.sin(s), 0.5 * np.cos(2 * s) * np.cos(t / 2) + 1]),
    )


def test_circle_counter_clockwise_and_radius():
    c = Circle(2.0, (1.0, 1.0))
    s = np.linspace(0, TWO_PI, 50)
    assert np.allclose(np.linalg.norm(c.value(s) - [1.0, 1.0], axis=1), 2.0)
    assert np.allclose(c.c_s(0.0), [0.0, 2.0])


def test_periodic_spline_through_waypoints_and_c2_closed():
    W = np.array([[0, 0, 0], [2, 0, 1], [2, 2, 0], [0, 2, 1.0]])
    sp = PeriodicSpline(W)
    assert np.allclose(sp.value(sp.knots[:-1]), W, atol=1e-12)
    eps = 1e-9
    for m in (sp.value, sp.c_s, sp.c_ss):
        assert np.allclose(m(eps), m(TWO_PI - eps), atol=1e-6)


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((2, 2)),
        np.array([[0, 0], [0, 0], [1, 1.0]]),
        np.array([[0, 0], [1, np.nan], [1, 1]]),
    ],
)
def test_periodic_spline_rejects_bad_waypoints(bad):
    with pytest.raises(ValueError):
        PeriodicSpline(bad)


def test_function_curve_finite_differences_are_accurate():
    # FunctionCurve without derivatives against the same curve with analytic ones.
    def c_s(s, t):
        return np.column_stack(
            [
                -(1.0 + 0.2 * np.sin(t)) * np.sin(s),
                np.cos(s) - 0.9 * np.sin(3 * s) * np.cos(t),
                np.cos(2 * s + t),
            ]
        )

    fd = FunctionCurve(_moving_curve_fn)
    s = np.linspace(0, TWO_PI, 64)
    assert np.max(np.abs(fd.c_s(s, 0.8) - c_s(s, 0.8))) < 1e-9
    exact = FunctionCurve(_moving_curve_fn, c_s=c_s)
    assert np.max(np.abs(exact.c_s(s, 0.8) - c_s(s, 0.8))) == 0.0
    c_ss = -np.column_stack(
        [(1.0 + 0.2 * np.sin(0.8)) * np.cos(s), np.sin(s) + 2.7 * np.cos(3 * s) * np.cos(0.8),
         2 * np.sin(2 * s + 0.8)]
    )  # fmt: skip
    assert np.max(np.abs(fd.c_ss(s, 0.8) - c_ss)) < 2e-9


def test_function_curve_must_be_vectorised():
    with pytest.raises(ValueError, match="vectorised"):
        FunctionCurve(lambda s, t: np.array([np.cos(s[0]), np.sin(s[0])]))
    with pytest.raises(ValueError, match="dimension"):
        FunctionCurve(_moving_curve_fn, n=2)


def test_ellipse_rejects_bad_axes_and_basis():
    with pytest.raises(ValueError):
        Ellipse(0.0, 1.0)
    with pytest.raises(ValueError):
        Ellipse(1.0, 1.0, (0, 0, 0), basis=[[1, 0, 0], [2, 0, 0]])


@pytest.mark.parametrize("curve", _curves(), ids=lambda c: type(c).__name__)
def test_grid_values_equal_values(curve):
    s = np.linspace(0, TWO_PI, 64, endpoint=False)
    for t in (0.0, 2.5, 2.5, 9.0):
        assert np.allclose(curve._value_grid(s, t), curve.value(s, t), atol=1e-14)
