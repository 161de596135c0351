"""Friction (MODEL.md §2.3), orifice flow and limits (§2.2), the reduced model against a
reference ODE solver (§2.1, §3), RK4 convergence, and the §7 open-loop behaviour."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from conftest import OPEN_LOOP_SINE, load, simulate
from hydrocli.model.friction import friction_curve, friction_force, holds_stick
from hydrocli.model.params import PlantParams
from hydrocli.model.plants import detailed, integrator, reduced

P = PlantParams()


def Ff(v, F_ext=0.0, p=P):
    return friction_force(v, F_ext, p.Fs_pos, p.Fs_neg, p.Fk_pos, p.Fk_neg, p.f_str, p.v_str, p.f_v, p.v_stick)


# ---------------------------------------------------------------- friction, §2.3 with thesis_rig


def test_thesis_rig_friction_numbers():
    assert (P.Fs_pos, P.Fs_neg, P.Fk_pos, P.Fk_neg) == (225.0, 225.0, 240.0, 220.0)
    assert (P.f_str, P.v_str, P.f_v, P.v_stick) == (-1700.0, 0.1, 20.0, 0.005)


@pytest.mark.parametrize("v", [0.0, 0.004, -0.004, 0.0049999])
@pytest.mark.parametrize("F_ext", [0.0, 100.0, -100.0, 224.9, -224.9, 225.0, -225.0])
def test_stick_band_balances_the_applied_force(v, F_ext):
    assert Ff(v, F_ext) == F_ext


@pytest.mark.parametrize("F_ext, expected", [(225.1, 225.0), (1e4, 225.0), (-225.1, -225.0), (-1e4, -225.0)])
def test_stick_band_clips_at_breakaway(F_ext, expected):
    assert Ff(0.0, F_ext) == expected
    assert Ff(0.003, F_ext) == expected


def test_breakaway_depends_on_direction():
    p = P.replace(Fs_pos=300.0, Fs_neg=150.0)
    assert Ff(0.0, 299.0, p) == 299.0
    assert Ff(0.0, 400.0, p) == 300.0
    assert Ff(0.0, -149.0, p) == -149.0
    assert Ff(0.0, -400.0, p) == -150.0


@pytest.mark.parametrize("v, expected", [
    (0.05, 240.0 - 1700.0 * 0.05),        # 155 N
    (-0.05, -220.0 + 1700.0 * 0.05),      # -135 N
    (0.005, 240.0 - 1700.0 * 0.005),      # 231.5 N: edge of the stick band is slip
    (-0.005, -220.0 + 1700.0 * 0.005),    # -211.5 N
    (0.099, 240.0 - 1700.0 * 0.099),      # 71.7 N
])
def test_stribeck_region(v, expected):
    assert Ff(v, F_ext=1e4) == pytest.approx(expected, rel=1e-12)
    assert Ff(v, F_ext=-1e4) == pytest.approx(expected, rel=1e-12)  # slip ignores F_ext


def test_stribeck_numbers_in_newton():
    assert Ff(0.05) == pytest.approx(155.0, rel=1e-12)
    assert Ff(-0.05) == pytest.approx(-135.0, rel=1e-12)


@pytest.mark.parametrize("v, expected", [(0.2, 244.0), (-0.2, -224.0), (0.1, 242.0), (-0.1, -222.0),
                                         (1.0, 260.0)])
def test_viscous_beyond_v_str(v, expected):
    assert Ff(v) == pytest.approx(expected, rel=1e-12)


def test_kinetic_friction_is_asymmetric():
    assert P.Fk_pos != P.Fk_neg
    assert Ff(0.2) + Ff(-0.2) == pytest.approx(20.0, rel=1e-12)  # 244 - 224
    assert Ff(0.0051) == pytest.approx(240.0 - 1700.0 * 0.0051)
    assert Ff(-0.0051) == pytest.approx(-220.0 + 1700.0 * 0.0051)


def test_holds_stick():
    hs = lambda v, F: holds_stick(v, F, P.Fs_pos, P.Fs_neg, P.v_stick)  # noqa: E731
    assert hs(0.0, 0.0) and hs(0.0049, 225.0) and hs(-0.0049, -225.0)
    assert not hs(0.0, 225.01) and not hs(0.0, -225.01)
    assert not hs(0.005, 0.0) and not hs(-0.005, 0.0)


def test_friction_curve_is_the_kernel_vectorised():
    v = np.array([-0.2, -0.05, 0.0, 0.05, 0.2])
    np.testing.assert_allclose(friction_curve(v, P), [-224.0, -135.0, 0.0, 155.0, 244.0], rtol=1e-12)
    assert friction_curve(np.array([0.0]), P, F_ext=500.0)[0] == 225.0


# ---------------------------------------------------------------- orifice flow and limits, §2.2

PD, FD = detailed.pack(P)


def test_flow_follows_eq_2_2():
    xv, PL = 5e-5, 2e6
    assert detailed._flow(xv, PL, PD) == pytest.approx(P.Cv * xv * math.sqrt(P.Ps - PL), rel=1e-14)
    assert detailed._flow(-xv, PL, PD) == pytest.approx(-P.Cv * xv * math.sqrt(P.Ps + PL), rel=1e-14)
    assert detailed._flow(xv, -PL, PD) == pytest.approx(P.Cv * xv * math.sqrt(P.Ps + PL), rel=1e-14)
    assert detailed._flow(0.0, PL, PD) == 0.0


def test_flow_clips_the_spool_at_its_stroke():
    assert P.xv_max == 1.27e-4
    PL = 1e6
    at_limit = P.Cv * 1.27e-4 * math.sqrt(P.Ps - PL)
    assert detailed._flow(1e-3, PL, PD) == pytest.approx(at_limit, rel=1e-14)
    assert detailed._flow(1.27e-4, PL, PD) == pytest.approx(at_limit, rel=1e-14)
    assert detailed._flow(-1e-3, -PL, PD) == pytest.approx(-at_limit, rel=1e-14)
    assert at_limit < P.Q_max  # thesis_rig: the spool limit binds before the flow limit


def test_flow_limit():
    assert P.Q_max == 3e-4
    p, _ = detailed.pack(P.replace(Cv=1e-3))  # big enough for the flow limit to bind
    assert 1e-3 * 1.27e-4 * math.sqrt(P.Ps) > 3e-4
    assert detailed._flow(1.27e-4, 0.0, p) == 3e-4
    assert detailed._flow(-1.27e-4, 0.0, p) == -3e-4
    assert detailed._flow(1e-5, 0.0, p) == pytest.approx(1e-3 * 1e-5 * math.sqrt(P.Ps), rel=1e-14)


@pytest.mark.parametrize("xv, PL", [(5e-5, 1.2e7), (-5e-5, -1.2e7), (1e-3, 2 * 1.0342e7)])
def test_flow_sqrt_guard(xv, PL):
    q = detailed._flow(xv, PL, PD)
    assert q == 0.0 and not math.isnan(q)


def test_reduced_model_sqrt_guard():
    p, f = reduced.pack(P)
    x = np.array([0.0, 0.0, 1.2 * P.Ps, 5e-5, 0.0, 0.0])  # PL above supply, spool opening into it
    dx = integrator.derivatives(reduced, x, 0.0, p, f)
    assert np.isfinite(dx).all()
    assert dx[2] == pytest.approx(-P.beta * x[2], rel=1e-14)  # no flow term, only leakage
    x[3] = -5e-5
    x[2] = -1.2 * P.Ps
    dx = integrator.derivatives(reduced, x, 0.0, p, f)
    assert dx[2] == pytest.approx(-P.beta * x[2], rel=1e-14)
    out = np.zeros(4)
    reduced.outputs(x, p, f, out)
    assert out[2] == 0.0


def test_reduced_derivatives_are_eq_2_3():
    p, f = reduced.pack(P)
    x = np.array([0.003, 0.02, 2e6, 4e-5, 0.0, 0.0])
    u = 1.5
    dx = integrator.derivatives(reduced, x, u, p, f)
    x1, x2, x3, x4 = x[:4]
    np.testing.assert_allclose(dx[:4], [
        x2,
        (-P.k * x1 - P.b * x2 + P.A * x3) / P.m,
        -P.alpha * x2 - P.beta * x3 + P.gamma * math.sqrt(P.Ps - x3) * x4,
        (-x4 + P.K * u) / P.tau,
    ], rtol=1e-13)
    assert P.alpha == pytest.approx(1.634e10, rel=1e-3)
    assert P.beta == pytest.approx(100.0, rel=1e-12)
    assert P.gamma == pytest.approx(2.276e10, rel=1e-3)


def test_pressure_clamp_and_stroke_limit():
    x = np.array([0.15, 0.3, 1.5 * P.Ps, 0.0, 0.0, 0.0])
    detailed.constrain(x, PD, FD)
    assert x[0] == P.x_max and x[1] == 0.0 and x[2] == P.Ps
    x = np.array([-0.15, 0.3, -1.5 * P.Ps, 0.0, 0.0, 0.0])
    detailed.constrain(x, PD, FD)
    assert x[0] == -P.x_max and x[1] == 0.3 and x[2] == -P.Ps  # inward velocity kept


def test_rate_limiter_and_amplifier():
    x = np.zeros(6)
    h = 1e-4
    ua = detailed.input_stage(x, 5.0, PD, FD, h)
    assert x[5] == pytest.approx(800.0 * h) and ua == pytest.approx(0.08)
    x[5] = 9.99
    ua = detailed.input_stage(x, 50.0, PD, FD, h)
    assert x[5] == pytest.approx(10.07) and ua == 10.0  # amplifier saturation at 10 V


# ---------------------------------------------------------------- reduced plant vs a reference solver

T = 1e-3
U = 0.5  # V, held constant (the engine holds u per tick; a constant u makes that exact)
N_TICKS = 200


def _rk4_trajectory(N, n=N_TICKS, u=U):
    p, f = reduced.pack(P)
    x = np.zeros(integrator.N_STATE)
    work = np.zeros((5, integrator.N_STATE))
    out = [x[:4].copy()]
    for _ in range(n):
        assert integrator.for_plant(reduced).advance(x, u, p, f, T, N, work)
        out.append(x[:4].copy())
    return np.array(out)


@pytest.fixture(scope="module")
def radau_reference():
    p, flags = reduced.pack(P)

    def f(t, x):
        return integrator.derivatives(reduced, np.r_[x, 0.0, 0.0], U, p, flags)[:4]

    sol = solve_ivp(f, (0.0, N_TICKS * T), np.zeros(4), method="Radau", rtol=1e-10,
                    atol=[1e-14, 1e-12, 1e-4, 1e-16],  # ~1e-10 of each state's scale
                    t_eval=np.arange(N_TICKS + 1) * T)
    assert sol.success
    return sol.y.T


@pytest.mark.slow
def test_reduced_rk4_agrees_with_radau(radau_reference):
    rk = _rk4_trajectory(10)
    scale = np.abs(radau_reference).max(axis=0)
    assert (scale > [1e-3, 1e-2, 1e5, 1e-6]).all()  # the case actually moves every state
    rel = np.abs(rk - radau_reference).max(axis=0) / scale
    # measured: about [1e-9, 6e-8, 1.3e-7, 3.4e-8] at N = 10
    assert rel.max() < 1e-6, rel


def test_rk4_convergence_is_fourth_order():
    fine = _rk4_trajectory(640)
    scale = np.abs(fine).max(axis=0)
    errs = {N: (np.abs(_rk4_trajectory(N) - fine) / scale).max() for N in (4, 8, 16)}
    for N in (4, 8):
        ratio = errs[N] / errs[2 * N]
        assert 12.0 < ratio < 20.0, (N, ratio, errs)


def test_engine_holds_u_per_tick_as_one_advance():
    """One tick of the engine equals one ``advance`` of T (a ZOH over the whole period)."""
    p, f = reduced.pack(P)
    x1 = np.zeros(6)
    x2 = np.zeros(6)
    work = np.zeros((5, 6))
    integrator.for_plant(reduced).advance(x1, U, p, f, T, 10, work)
    for _ in range(10):
        integrator.for_plant(reduced).advance(x2, U, p, f, T / 10, 1, work)
    np.testing.assert_allclose(x1, x2, rtol=1e-13, atol=1e-300)


# ---------------------------------------------------------------- MODEL.md §7, open loop


@pytest.fixture(scope="module")
def open_loop_sine():
    cfg = load(OPEN_LOOP_SINE)
    assert cfg.duration == 10.0 and cfg.plant.model == "detailed" and cfg.plant.spring == "linear"
    res = simulate(cfg)
    assert res.status == "complete"
    t = res.signal("t")
    m = (t >= 7.0) & (t <= 10.0)
    return {name: res.signal(name)[m] for name in ("position_true", "velocity_true", "load_pressure_true", "friction")}


def test_open_loop_position_peak_to_peak(open_loop_sine):
    p2p = np.ptp(open_loop_sine["position_true"])
    assert p2p == pytest.approx(0.0163, rel=0.05)  # MODEL.md §7 (corrected): about 16.3 mm


def test_open_loop_velocity_peak(open_loop_sine):
    vmax = np.abs(open_loop_sine["velocity_true"]).max()
    assert vmax == pytest.approx(0.053, rel=0.05)  # MODEL.md §7: up to about 0.053 m/s


def test_open_loop_pressure_range_as_in_model_md(open_loop_sine):
    # MODEL.md §7 (corrected): load pressure between about -12.1 and +12.0 bar
    pl = open_loop_sine["load_pressure_true"]
    assert pl.min() == pytest.approx(-12.1e5, rel=0.05)
    assert pl.max() == pytest.approx(12.0e5, rel=0.05)


def test_open_loop_pressure_range_obeys_the_quasi_static_bound(open_loop_sine):
    """The friction-dominated pressure wave: over a cycle the piston goes from one end, where
    A*PL balances k*d + Ff - F_offset with friction at +breakaway, to the other end with friction
    at -breakaway, so range(PL) >= (k*p2p(x1) + Fs_pos + Fs_neg)/A."""
    x, pl = open_loop_sine["position_true"], open_loop_sine["load_pressure_true"]
    bound = (P.k * np.ptp(x) + P.Fs_pos + P.Fs_neg) / P.A
    rng = np.ptp(pl)
    assert rng >= 0.97 * bound, (rng, bound)
    # and the wave is close to the quasi-static picture, not dominated by dynamics
    # (measured: 24.1 bar against a 21.8 bar bound)
    assert rng <= 1.25 * bound, (rng, bound)


def test_open_loop_friction_is_bounded_by_the_model(open_loop_sine):
    ff = open_loop_sine["friction"]
    v = open_loop_sine["velocity_true"]
    assert np.abs(ff).max() <= max(P.Fs_pos, P.Fk_pos, P.Fk_neg) + P.f_v * 0.1 + 1e-9
    slip = np.abs(v) >= P.v_stick
    assert (np.sign(ff[slip]) == np.sign(v[slip])).all()  # friction opposes the motion in slip
