"""UAV side of docs/model.md: the exact plant, the centroid average (M9), tracking (M10-M12),
avoidance (M13, M16) and switching (M14), on hand-computed cases and an ODE oracle."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from baselines.uav import (
    DEN_EPS,
    avoidance,
    collision_imminent,
    tracking_rate,
)
from recon_env import ReconConfig, ReconCore
from recon_env.sim.core import uav_plant
from recon_env.task.controllers import uav_action_from_obs
from recon_env.task.observations import OnBoardObserver

V, T = 50.0, 1e-3


# ---------------------------------------------------------------- plant
def test_plant_constant_rate_is_the_closed_form_circle():
    p0, th0, w = np.array([0.3, -0.2]), 0.7, 123.0
    p, th = p0.copy(), np.float64(th0)
    centre = p0 + (V / w) * np.array([-np.sin(th0), np.cos(th0)])
    for k in range(1, 501):
        p, th = uav_plant(p, th, np.float64(w), V, T)
        ang = th0 + w * k * T
        exact = centre + (V / w) * np.array([np.sin(ang), -np.cos(ang)])
        np.testing.assert_allclose(p, exact, rtol=0, atol=1e-11)
        assert abs(np.angle(np.exp(1j * (th - ang)))) < 1e-10
        assert -np.pi <= th < np.pi


def test_plant_matches_high_accuracy_ode_for_piecewise_constant_rates():
    rng = np.random.default_rng(0)
    rates = rng.uniform(-300, 300, 200)
    p, th = np.array([1.0, 2.0]), np.float64(-2.0)
    y = np.array([1.0, 2.0, -2.0])
    for w in rates:
        sol = solve_ivp(
            lambda t, s, w=w: [V * np.cos(s[2]), V * np.sin(s[2]), w],
            (0.0, T),
            y,
            method="DOP853",
            rtol=1e-13,
            atol=1e-13,
        )
        y = sol.y[:, -1]
        p, th = uav_plant(p, th, np.float64(w), V, T)
        np.testing.assert_allclose(p, y[:2], rtol=0, atol=1e-10)
        assert abs(np.angle(np.exp(1j * (th - y[2])))) < 1e-10


def test_plant_straight_line_limit_is_stable():
    p0, th0 = np.array([0.0, 0.0]), np.float64(0.4)
    straight = p0 + V * T * np.array([np.cos(th0), np.sin(th0)])
    p, th = uav_plant(p0, th0, np.float64(0.0), V, T)
    np.testing.assert_array_equal(p, straight)
    assert th == th0
    for w in (1e-12, 1e-8, 1e-5):
        p, _ = uav_plant(p0, th0, np.float64(w), V, T)
        assert np.all(np.isfinite(p))
        np.testing.assert_allclose(p, straight, rtol=0, atol=V * T * w * T)


def test_plant_clips_rate_and_latency_delays_it():
    cfg = ReconConfig.paper(omega_max=400.0)
    core = ReconCore(cfg, 2)
    core.reset([np.random.default_rng(0), np.random.default_rng(1)])
    _, w = core.advance(np.zeros((2, 7, 2)), np.full((2, 4), 1e5))
    np.testing.assert_array_equal(w, 400.0)
    lat = ReconCore(cfg.replace(actuation_latency=1), 1)
    lat.reset([np.random.default_rng(0)])
    chosen = np.random.default_rng(3).uniform(-500, 500, (6, 1, 4))
    applied = [lat.advance(np.zeros((1, 7, 2)), c)[1] for c in chosen]
    np.testing.assert_array_equal(applied[0], 0.0)  # nothing chosen before k = 0
    for k in range(1, 6):
        np.testing.assert_array_equal(applied[k], np.clip(chosen[k - 1], -400, 400))


# ---------------------------------------------------------------- M9
def test_uav_centroid_is_mean_of_compensated_uav_table():
    for graph in ("complete", "ring"):
        cfg = ReconConfig.paper(graph=graph)
        core = ReconCore(cfg, 1)
        core.reset([np.random.default_rng(7)])
        rng = np.random.default_rng(0)
        for _ in range(10):
            core.advance(rng.normal(0, 50, (1, 7, 2)), np.zeros((1, 4)))
            age = core.k[0] - core.uav_tab_stamp[0]
            expect = (core.uav_tab_cen[0] + (age * cfg.T)[:, None] * core.uav_tab_vel[0]).mean(0)
            np.testing.assert_allclose(core.uav_view().chat[0], expect, rtol=1e-13)
            # UAVs hear every broadcast: their table is a complete-graph receiver's table
            assert np.all(age <= 6)


# ---------------------------------------------------------------- M10-M12
def test_tracking_rate_on_orbit_is_v_over_d():
    # at (1, 0) from the centroid, flying +y on an orbit of radius 1: omega = V / d
    w = tracking_rate(
        np.array([1.0, 0.0]), np.array([1.0, 0.0]), np.zeros(2), np.float64(0.0),
        np.float64(1.0), np.float64(1.0), V=1.0, q=1.0, T=1.0, omega_max=10.0,
    )  # fmt: skip
    assert w == pytest.approx(1.0, rel=1e-15)


def test_tracking_rate_hand_computed_general_case():
    # delta = (2, 0), delta_prev = (1.9, .1), dc = (.1, 0), theta = pi/2, d = 1
    # V = 2, q = 3, T = .5: r = 2, r_prev = 1.81, r_dot = .38, dp = (.2, -.1)
    # beta = (-2 * .02 + .01) / .25 = -.12; num = -4 - 9 * 1.5 - 2.28 + .12 = -19.66
    # den = V delta . eta = 2 * (2, 0) . (-1, 0) = -4 -> Omega = 4.915
    args = (np.array([2.0, 0.0]), np.array([1.9, 0.1]), np.array([0.1, 0.0]))
    w = tracking_rate(*args, np.float64(0.0), np.float64(1.0), np.float64(1.0),
                      V=2.0, q=3.0, T=0.5, omega_max=10.0)  # fmt: skip
    assert w == pytest.approx(4.915, rel=1e-12)
    w = tracking_rate(*args, np.float64(0.0), np.float64(1.0), np.float64(1.0),
                      V=2.0, q=3.0, T=0.5, omega_max=3.0)  # fmt: skip
    assert w == 3.0  # M12 clip


@pytest.mark.parametrize(
    ("delta", "heading", "expected"),
    [
        ((1.0, 0.0), 0.0, -300.0),  # den exactly 0 -> +1e-9, num < 0
        ((0.0, 0.0), 1.0, -300.0),  # UAV exactly on the centroid
        ((1.0, -4e-10), 0.0, 300.0),  # den = -4e-10 -> -1e-9, num < 0
    ],
)
def test_m11_guard(delta, heading, expected):
    delta = np.array(delta)
    w = tracking_rate(
        delta, delta, np.zeros(2), np.cos(np.float64(heading)), np.sin(np.float64(heading)),
        np.float64(1.0), V=1.0, q=1.0, T=1e-3, omega_max=300.0,
    )  # fmt: skip
    assert np.isfinite(w) and w == expected


def test_m11_guard_replaces_small_denominators_exactly():
    # den = V * delta . eta = -4e-10 (|den| < 1e-9) is replaced by -1e-9
    delta = np.array([1.0, -4e-10])
    num = -1.0  # -V^2 with r = d^2/2, r_dot = 0, beta = 0
    w = tracking_rate(
        delta, delta, np.zeros(2), np.float64(1.0), np.float64(0.0), np.sqrt(delta @ delta),
        V=1.0, q=1.0, T=1e-3, omega_max=1e12,
    )  # fmt: skip
    assert w == pytest.approx(num / -DEN_EPS, rel=1e-6)


# ---------------------------------------------------------------- M16, M13, M14
def vel(theta):
    return V * np.array([np.cos(theta), np.sin(theta)])


@pytest.mark.parametrize(
    ("mu", "u_m", "u_j", "imminent"),
    [
        ((0.5, 0.0), vel(0.0), vel(np.pi), True),  # head-on: t* = 5 ms, miss = 0
        ((0.5, 0.05), vel(0.0), vel(np.pi), True),  # miss 5 cm < d_safe
        ((0.5, 0.2), vel(0.0), vel(np.pi), False),  # miss 20 cm > d_safe
        ((-0.5, 0.0), vel(0.0), vel(np.pi), False),  # moving apart: t* < 0
        ((1.5, 0.0), vel(0.0), vel(np.pi), False),  # t* = 15 ms > tau_h
        ((0.5, 0.0), vel(0.3), vel(0.3), False),  # no relative motion
    ],
)
def test_m16_closest_point_of_approach(mu, u_m, u_j, imminent):
    got = collision_imminent(np.array(mu), u_j - u_m, tau_h=0.01, d_safe=0.1)
    assert bool(got) is imminent


AVOID = {"V": V, "R_c": 1.7513, "omega_max": 300.0, "tau_h": 0.01, "d_safe": 0.1}


@pytest.mark.slow
def test_m13_head_on_both_turn_apart():
    # UAV 0 at the origin flying +x, UAV 1 at (.5, 0) flying -x (the paper's example)
    pos = np.array([[0.0, 0.0], [0.5, 0.0]])
    th = np.array([0.0, np.pi])
    mu = pos[None, :, :] - pos[:, None, :]
    u = np.stack([vel(t) for t in th])
    w, active = avoidance(mu, np.broadcast_to(u, mu.shape), ~np.eye(2, dtype=bool),
                          np.cos(th), np.sin(th), **AVOID)  # fmt: skip
    np.testing.assert_array_equal(active, [True, True])
    np.testing.assert_array_equal(w, [-300.0, -300.0])  # sgn(0) = -1: both clockwise
    # one step later they are further apart than flying straight on
    p_turn = np.stack([uav_plant(pos[m], th[m], w[m], V, T)[0] for m in range(2)])
    p_straight = np.stack([uav_plant(pos[m], th[m], 0.0, V, T)[0] for m in range(2)])
    sep = lambda p: np.linalg.norm(p[0] - p[1])  # noqa: E731
    assert sep(p_turn) > sep(p_straight)


def test_m13_sign_follows_cross_product():
    # intruder ahead-left crossing: S = (mu x u_m) / |mu|^2 with mu = (.3, .1), u_m = (V, 0)
    mu = np.array([[[0.0, 0.0], [0.3, 0.1]]])[0][None]  # (1, J=2, 2) slot 0 is self
    mask = np.array([[False, True]])
    u_other = np.array([[[0.0, 0.0], [-V, -V / 3]]])  # aims at UAV 0: imminent
    w, active = avoidance(mu, u_other, mask, np.array([1.0]), np.array([0.0]), **AVOID)
    s = (0.3 * 0.0 - 0.1 * V) / (0.3**2 + 0.1**2)
    assert active[0] and s < 0 and w[0] == -300.0
    mu2 = mu * np.array([1.0, -1.0])  # mirror: intruder ahead-right
    u2 = u_other * np.array([1.0, -1.0])
    w2, active2 = avoidance(mu2, u2, mask, np.array([1.0]), np.array([0.0]), **AVOID)
    assert active2[0] and w2[0] == 300.0


def test_m13_distance_trigger_and_range():
    mu = np.array([[[0.0, 0.0], [1.0, 0.5]]])
    u_other = np.array([[[0.0, 0.0], vel(0.0)]])  # same velocity: never imminent under CPA
    mask = np.array([[False, True]])
    c, s = np.array([1.0]), np.array([0.0])
    assert not avoidance(mu, u_other, mask, c, s, **AVOID)[1][0]
    assert avoidance(mu, u_other, mask, c, s, **AVOID, trigger="distance")[1][0]
    far = mu * 2.0  # 2.24 m > R_c
    assert not avoidance(far, u_other, mask, c, s, **AVOID, trigger="distance")[1][0]


def test_m14_switching_in_the_closed_loop():
    cfg = ReconConfig.paper()
    core = ReconCore(cfg, 1)
    state = {
        "ugv_pos": np.random.default_rng(0).uniform(-1.7, 1.7, (7, 2)),
        "ugv_vel": np.zeros((7, 2)),
        "uav_pos": np.array([[0.0, 0.0], [0.5, 0.02], [3.0, 3.0], [-3.0, 3.0]]),
        "uav_heading": np.array([0.0, np.pi, 0.0, 1.0]),
    }
    core.reset([np.random.default_rng(0)], [state])
    view = core.uav_view()
    omega, active = uav_action_from_obs(OnBoardObserver(cfg).uav(core), cfg)
    np.testing.assert_array_equal(active[0], [True, True, False, False])
    np.testing.assert_array_equal(omega[0, :2], -cfg.omega_max)
    delta = view.pos[0, 2:] - view.chat[0]
    trk = tracking_rate(
        delta, delta, np.zeros_like(delta), np.cos(view.heading[0, 2:]),
        np.sin(view.heading[0, 2:]), np.asarray(cfg.d[2:]),
        V=cfg.V, q=cfg.q, T=cfg.T, omega_max=cfg.omega_max,
    )  # fmt: skip
    np.testing.assert_array_equal(omega[0, 2:], trk)


def test_m10_first_step_uses_current_values_then_memory():
    cfg = ReconConfig.paper()
    core = ReconCore(cfg, 1)
    core.reset([np.random.default_rng(0)])
    v0 = core.uav_view()
    np.testing.assert_array_equal(v0.prev_pos, v0.pos)
    np.testing.assert_array_equal(v0.prev_chat, v0.chat)
    p0, c0 = v0.pos.copy(), v0.chat.copy()
    core.advance(np.zeros((1, 7, 2)), np.zeros((1, 4)))
    v1 = core.uav_view()
    np.testing.assert_array_equal(v1.prev_pos, p0)
    np.testing.assert_array_equal(v1.prev_chat, c0)
