"""FieldParams validation: every bad value names the parameter and the rule."""

import math

import numpy as np
import pytest

from flightvf.params import FieldParams, ParameterError, default_skew


def test_defaults_are_the_paper_2d_static_gains():
    p = FieldParams()
    assert (p.v_r, p.k_G, p.lam, p.B_in, p.B_in0, p.k_B, p.h) == (
        1.0,
        2.0,
        0.1,
        0.05,
        0.1,
        10.0,
        0.2,
    )
    assert p.M is None


@pytest.mark.parametrize("name", ["v_r", "k_G", "lam", "B_in", "B_in0", "k_B", "h"])
@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, "abc"])
def test_positive_finite_rules(name, bad):
    with pytest.raises(ParameterError) as err:
        FieldParams(**{name: bad})
    assert err.value.name == name
    assert name in str(err.value)


def test_B_in0_must_exceed_B_in():
    with pytest.raises(ParameterError) as err:
        FieldParams(B_in=0.1, B_in0=0.1)
    assert err.value.name == "B_in0" and "B_in" in err.value.rule


@pytest.mark.parametrize(
    "M, rule",
    [
        ([[0, 1], [1, 0]], "skew"),
        ([[0, -1, 0], [1, 0, 0]], "square"),
        ([[0, np.nan], [-np.nan, 0]], "finite"),
        ([[0, 0], [0, 0]], "zero"),
        ([1, 2], "square"),
    ],
)
def test_bad_M(M, rule):
    with pytest.raises(ParameterError) as err:
        FieldParams(M=M)
    assert err.value.name == "M" and rule in err.value.rule


def test_skew_default_even_and_required_odd():
    for n in (2, 4, 6):
        M = FieldParams().skew(n)
        assert np.allclose(M, -M.T)
        assert abs(np.linalg.det(M)) == pytest.approx(1.0)
    with pytest.raises(ParameterError) as err:
        FieldParams().skew(3)
    assert err.value.name == "M" and "odd" in err.value.rule
    with pytest.raises(ParameterError):
        default_skew(5)


def test_skew_wrong_dimension():
    p = FieldParams(M=[[0, -1, 0], [1, 0, 0], [0, 0, 0]])
    assert p.skew(3).shape == (3, 3)
    with pytest.raises(ParameterError) as err:
        p.skew(2)
    assert err.value.name == "M" and "(2, 2)" in err.value.rule


def test_M_is_read_only_and_replace_revalidates():
    p = FieldParams(M=[[0, -1], [1, 0]])
    with pytest.raises(ValueError):
        p.M[0, 0] = 1.0
    q = p.replace(k_B=40.0)
    assert q.k_B == 40.0 and q == FieldParams(M=[[0, -1], [1, 0]], k_B=40.0)
    with pytest.raises(ParameterError):
        p.replace(h=-1)


def test_pickle_round_trip_keeps_validation():
    import pickle

    p = FieldParams(M=[[0, -1, 0], [1, 0, 0], [0, 0, 0]], k_B=40.0)
    q = pickle.loads(pickle.dumps(p))
    assert q == p and not q.M.flags.writeable


@pytest.mark.parametrize(
    "lam,B_in,B_in0,name",
    [(math.inf, 0.1, 0.2, "lam"), (0.3, -1.0, 0.2, "B_in"), (0.3, 0.2, math.nan, "B_in0"),
     (0.3, 0.2, 0.1, "B_in0")],
)  # fmt: skip
def test_with_clearance_is_replace_of_three_gains(lam, B_in, B_in0, name):
    """The vehicle margin's copy: the same params as replace(), the same refusals."""
    p = FieldParams(M=[[0, -1, 0], [1, 0, 0], [0, 0, 0]], k_B=40.0, v_r=1.5)
    q = p.with_clearance(0.3, 0.2, 0.4)
    assert q == p.replace(lam=0.3, B_in=0.2, B_in0=0.4)
    assert q.M is p.M and not q.M.flags.writeable
    with pytest.raises(ParameterError) as err:
        p.with_clearance(lam, B_in, B_in0)
    assert err.value.name == name
    with pytest.raises(ParameterError) as err2:
        p.replace(lam=lam, B_in=B_in, B_in0=B_in0)
    assert err2.value.name == name
