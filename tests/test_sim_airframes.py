"""Airframes as data, the rotor model, ground effect, pacing, spawning."""

from __future__ import annotations

import time

import numpy as np
import pybullet as p
import pytest

from sim.airframes import AirframeError, builtin_airframes, load_airframe
from sim.motors import Motors
from sim.world import World


def test_shipped_airframes_and_their_public_figures():
    assert {"cf2x", "generic_quad"} <= set(builtin_airframes())
    cf = load_airframe("cf2x")
    assert cf.mass == 0.027 and cf.inertia == (1.4e-5, 1.4e-5, 2.17e-5)
    assert (cf.arm, cf.kf, cf.km) == (0.0397, 3.16e-10, 7.94e-12)
    assert cf.max_thrust / cf.weight == pytest.approx(2.25)
    big = load_airframe("generic_quad")
    assert big.mass == pytest.approx(1.5)


@pytest.mark.parametrize("name", ["cf2x", "generic_quad"])
def test_pybullet_body_uses_the_urdf_mass_and_inertia(name):
    w = World(airframe=name)
    info = p.getDynamicsInfo(w.vehicles[0].body, -1, physicsClientId=w.client)
    af = w.airframe
    assert info[0] == pytest.approx(af.mass)
    assert np.allclose(info[2], af.inertia, rtol=1e-9)
    w.close()


def test_bullet_damping_is_off_so_a_disarmed_fall_is_free_fall():
    w = World(airborne=False, positions=[(0.0, 0.0, 20.0)], drag=True)
    v = w.vehicles[0]
    assert not v.armed
    w.run(1.0)
    s = v.true_state
    # Disarmed rotors spin down and give no drag; only gravity acts.
    assert s.vel[2] == pytest.approx(-9.81, rel=1e-3)
    assert s.pos[2] == pytest.approx(20.0 - 0.5 * 9.81, abs=0.03)


def test_bad_airframe_files_name_the_field(tmp_path):
    with pytest.raises(AirframeError, match="unknown name"):
        load_airframe("nope")
    src = (load_airframe("cf2x").urdf.parent / "cf2x.toml").read_text()
    (tmp_path / "cf2x.urdf").write_text(load_airframe("cf2x").urdf.read_text())
    bad = tmp_path / "bad.toml"
    bad.write_text(
        src.replace('urdf = "cf2x.urdf"', 'urdf = "cf2x.urdf"').replace(
            "kf = 3.16e-10", "kf = -1.0"
        )
    )
    with pytest.raises(AirframeError, match="kf"):
        load_airframe(bad)
    bad.write_text(src.replace("thrust_to_weight = 2.25", "thrust_to_weight = 0.9"))
    with pytest.raises(AirframeError, match="thrust_to_weight"):
        load_airframe(bad)
    bad.write_text(src.replace('urdf = "cf2x.urdf"', 'urdf = "missing.urdf"'))
    with pytest.raises(AirframeError, match="urdf"):
        load_airframe(bad)


def test_rotor_lag_thrust_and_torque():
    af = load_airframe("cf2x")
    m = Motors(af, 1.0 / 240.0)
    w = af.hover_rpm
    for _ in range(240):  # 1 s >> tau: at the command
        T, tx, ty, tz = m.step(w, w, w, w)
    assert T == pytest.approx(af.weight, rel=1e-9)
    assert abs(tx) < 1e-15 and abs(ty) < 1e-15 and abs(tz) < 1e-15
    m.reset(0.0)
    T1 = m.step(w, w, w, w)[0]
    # One step of a first-order lag: ω = (1 - e^{-dt/τ}) ω_cmd
    a = 1.0 - np.exp(-(1.0 / 240.0) / af.motor_tau_up)
    assert T1 == pytest.approx(4 * af.kf * (a * w) ** 2)
    m.reset(w)
    T, tx, ty, tz = m.step(1e9, 1e9, 1e9, 1e9)  # saturated at max_rpm
    assert max(m.rpm) <= af.max_rpm
    # Speeding up the +dir pair yaws the body the +z way.
    m.reset(w)
    hi, lo = 1.1 * w, 0.9 * w
    d = af.motor_dir
    cmd = [hi if di > 0 else lo for di in d]
    for _ in range(100):
        _, _, _, tz = m.step(*cmd)
    assert tz > 0


def test_hover_rpm_matches_the_weight_and_ground_effect_lowers_it():
    def hover(z, ge, seconds=3.0):
        w = World(airborne=True, positions=[(0.0, 0.0, z)], ground_effect=ge)
        w.run(seconds)
        v = w.vehicles[0]
        return float(np.mean(v.rpm)), v.true_state.pos[2]

    af = load_airframe("cf2x")
    assert hover(1.0, False)[0] == pytest.approx(af.hover_rpm, rel=2e-3)
    assert hover(1.0, True)[0] == pytest.approx(af.hover_rpm, rel=2e-3)  # far from the ground
    # Near the ground the same weight needs less rotor speed. The cushion is stiff
    # (thrust ~ 1/h²), so the position loop settles slowly: a few cm high after 10 s.
    rpm_ge, z_ge = hover(0.06, True, seconds=10.0)
    rpm, z = hover(0.06, False)
    assert abs(z - 0.06) < 1e-3
    assert 0.06 < z_ge < 0.08
    assert rpm_ge < 0.975 * rpm
    m = Motors(af, 1.0 / 240.0)
    m.reset(af.hover_rpm)
    w = af.hover_rpm
    T_free = m.step(w, w, w, w)[0]
    q = af.prop_radius / (4.0 * 0.06)
    assert m.step(w, w, w, w, height=0.06)[0] == pytest.approx(
        T_free * (1.0 + af.ground_effect_coeff * q * q)
    )


def test_generic_quad_takes_off_and_lands():
    w = World(airframe="generic_quad")
    v = w.vehicles[0]
    v.takeoff(2.0)
    w.run(6.0)
    assert abs(v.true_state.pos[2] - 2.0) < 0.05 and v.mode == "hold"
    v.land()
    w.run(8.0)
    assert v.landed and not v.armed


def test_vehicles_spawn_spaced_on_the_ground_under_the_scenario_start():
    w = World("paper-2d-dynamic", n_vehicles=3, spacing=0.7)
    P = np.array([v.true_state.pos for v in w.vehicles])
    assert np.allclose(P[:, 0], 2.2 + 0.7 * np.arange(3))
    assert np.allclose(P[:, 1], -0.3)
    assert np.allclose(P[:, 2], w.vehicles[0].rest_height)
    assert all(v.landed and not v.armed for v in w.vehicles)
    with pytest.raises(ValueError, match="positions"):
        World(n_vehicles=2, positions=[(0, 0, 1)])


def test_realtime_factor_paces_the_run():
    w = World(realtime_factor=4.0)
    t0 = time.perf_counter()
    w.run(0.5)
    assert time.perf_counter() - t0 >= 0.5 / 4.0 * 0.95
    assert w.t == pytest.approx(0.5)
