"""The inner loop's pieces: the mixer inverts the rotor model and desaturates in
PX4's order; the attitude law is zero at the target and pushes toward it."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.airframes import load_airframe
from sim.control import InnerLoop
from sim.motors import Motors
from sim.state import quat_to_matrix, rpy_to_quat

AF = load_airframe("cf2x")
DT = 1.0 / 240.0


def _wrench(rpm):
    """The rotor model's steady wrench for constant rotor speeds."""
    m = Motors(AF, DT)
    m.reset(0.0)
    m.rpm = list(rpm)
    m.alpha_up = m.alpha_down = 1.0  # no lag: the wrench of exactly these speeds
    return m.step(*rpm)


@settings(max_examples=200, deadline=None)
@given(
    st.floats(0.3, 1.6),
    st.floats(-1.0, 1.0),
    st.floats(-1.0, 1.0),
    st.floats(-1.0, 1.0),
)
def test_mixer_inverts_the_rotor_model_or_stays_in_range(thrust, roll, pitch, yaw):
    c = InnerLoop(AF, DT)
    T = thrust * AF.weight
    scale = 0.2 * AF.weight * AF.arm  # torques up to a fraction of what the rotors can give
    tx, ty, tz = roll * scale, pitch * scale, yaw * scale * AF.km / AF.kf
    rpm = c.mix(T, tx, ty, tz)
    assert all(AF.idle_rpm - 1e-6 <= w <= AF.max_rpm + 1e-6 for w in rpm)
    T2, tx2, ty2, tz2 = _wrench(rpm)
    # The plain inverse of the rotor model; if it fits the rotor range, the mixer is exact.
    rp = [c.mix_roll[i] * tx + c.mix_pitch[i] * ty for i in range(4)]
    f = [T / 4 + rp[i] + c.mix_yaw[i] * tz for i in range(4)]
    if c.f_min <= min(f) and max(f) <= c.f_max:
        assert T2 == pytest.approx(T, rel=1e-9)
        assert tx2 == pytest.approx(tx, abs=1e-12)
        assert ty2 == pytest.approx(ty, abs=1e-12)
        assert tz2 == pytest.approx(tz, abs=1e-13)
    elif max(rp) - min(rp) <= c.f_max - c.f_min:
        # roll and pitch always kept when they fit; yaw only reduced, never reversed
        assert tx2 == pytest.approx(tx, abs=1e-12)
        assert ty2 == pytest.approx(ty, abs=1e-12)
        assert tz2 * math.copysign(1.0, tz) >= -1e-15  # never reversed (up to roundoff)
        assert abs(tz2) <= abs(tz) * (1 + 1e-9) + 1e-15


def test_desaturation_keeps_roll_and_pitch_and_gives_up_yaw():
    c = InnerLoop(AF, DT)
    T = AF.weight
    tx = 0.15 * AF.weight * AF.arm
    tz = 10.0 * tx  # far more yaw than the rotors can give on top
    rpm = c.mix(T, tx, 0.0, tz)
    _, tx2, ty2, tz2 = _wrench(rpm)
    assert tx2 == pytest.approx(tx, rel=1e-9)
    assert abs(ty2) < 1e-12
    assert 0.0 < tz2 < tz  # yaw in the right sense, but only what fits


@pytest.mark.parametrize("axis", [0, 1])
def test_attitude_law_is_zero_at_the_target_and_restoring_off_it(axis):
    c = InnerLoop(AF, DT)
    c.reset(yaw=0.3)
    R0 = quat_to_matrix(*rpy_to_quat(0.0, 0.0, 0.3))
    # hover at the target: rotor commands equal (no torque requested)
    rpm = c.update(0, 0, 1, 0, 0, 0, R0, 0, 0, 0)
    assert max(rpm) - min(rpm) < 1e-6 * max(rpm)
    ang = [0.0, 0.0, 0.3]
    ang[axis] = 0.2  # tilted by 0.2 rad about body x (roll) or y (pitch)
    R = quat_to_matrix(*rpy_to_quat(*ang))
    c.reset(yaw=0.3)
    rpm = c.update(0, 0, 1, 0, 0, 0, R, 0, 0, 0)
    _, tx, ty, _ = _wrench(rpm)
    torque = (tx, ty)[axis]
    assert torque < 0.0  # back toward level
    assert math.isfinite(torque)
