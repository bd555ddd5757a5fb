import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from flightvf import frames

finite = st.floats(-1e3, 1e3, allow_nan=False)


@given(st.tuples(finite, finite, finite))
def test_enu_ned_round_trip(v):
    v = np.array(v)
    assert np.allclose(frames.ned_to_enu(frames.enu_to_ned(v)), v)


def test_axes():
    # East-North-Up (1, 2, 3) is North 2, East 1, Down -3.
    assert np.allclose(frames.enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])


def test_yaw():
    # Facing East in ENU (yaw 0) is yaw +90 deg in NED.
    assert math.isclose(frames.yaw_enu_to_ned(0.0), math.pi / 2)
    assert math.isclose(frames.yaw_ned_to_enu(frames.yaw_enu_to_ned(0.3)), 0.3)


def _rot(q):
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@given(st.tuples(finite, finite, finite, finite).filter(lambda q: sum(a * a for a in q) > 1e-3))
def test_quaternion_maps_body_vectors_consistently(q):
    q = np.array(q) / np.linalg.norm(q)
    q_ned = frames.quat_enu_flu_to_ned_frd(q)
    flu_to_frd = np.diag([1.0, -1.0, -1.0])
    body = np.array([0.3, -0.7, 1.1])
    world_enu = _rot(q) @ body
    world_ned = _rot(q_ned) @ (flu_to_frd @ body)
    assert np.allclose(frames.enu_to_ned(world_enu), world_ned, atol=1e-9)
    back = frames.quat_ned_frd_to_enu_flu(q_ned)
    assert np.allclose(_rot(back), _rot(q), atol=1e-9)


@given(st.tuples(*[st.floats(allow_nan=False, allow_infinity=False)] * 3))
def test_swap_in_floats_is_the_matrix_product_to_the_bit(v):
    """frames.swap_enu_ned (the commander's per-tick conversion) gives enu_to_ned's and
    ned_to_enu's numbers for every finite vector, the sign of a zero included."""
    x, y, z = v
    got = np.array(frames.swap_enu_ned(x, y, z))
    for want in (frames.enu_to_ned(np.array([x, y, z])), frames.ned_to_enu(np.array([x, y, z]))):
        assert np.array_equal(got, want)
        assert np.array_equal(np.signbit(got), np.signbit(want))
