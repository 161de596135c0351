"""The rate limiter under continuous controller timing (hydrocli.model.controllers.continuous)
against an independent fine-step reference.

The reference integrates the closed loop of a continuous-timing config with its own classical
RK4 at a fixed step h_ref and the rate limiter (MODEL.md §2.2 block 1, |du_rl/dt| <= R) as a
state of its own, with a steep first-order approach to the command:

    du_rl/dt = clip((u - u_rl)/eps, -R, +R),    u_a = clip(u_rl, -u_sat, +u_sat)

It shares with hydroservo only the plant's blocks 3-6 (``detailed.derivatives``), the plant's
after-step constraints and the law (``continuous.law_continuous``); the limiter, the amplifier,
the stage times and the integration are its own.  Its eps is a lag (u_rl trails an unbound
command by eps*du/dt), so its error is first order in eps; for trajectories it is extrapolated
to eps -> 0 (Richardson: 2*ref(eps) - ref(2*eps) at eps = h_ref = 1 us); for the 10 s statistics
h_ref = eps = 10 us (the limit cycle's RMS error moves by 0.1 % between 10 us and 2.5 us).

hydroservo's continuous timing must approach it as its substep h = T/N shrinks, and
``sim_ch4_k4_2000`` must limit-cycle already at the thesis's own step (h = 1 ms, substeps=1),
as the thesis's Fig. 4.7 shows.  ``python tests/test_limiter_reference.py`` prints the
convergence table of docs/model.md, ``... --family`` the README's table of every
continuous-timing preset.
"""

from __future__ import annotations

import sys
from functools import lru_cache

import numpy as np
import pytest
from numba import njit

from conftest import CONFIGS
from hydrocli.config import load_config
from hydrocli.judge import metrics
from hydrocli.core.kernels import variant
from hydrocli.model.controllers import continuous
from hydrocli.model.controllers.continuous import CT, law_continuous
from hydrocli.model.controllers.law import BS
from hydrocli.model.plants import detailed
from hydrocli.run.build import build
from hydrocli.run.runner import simulate

#: the reference's RK4 step [s] and the limiter's approach time constant eps [s], for the 10 s runs
H_REF = 1e-5
EPS = 1e-5
#: the same for the trajectories of the first WINDOW seconds (extrapolated in eps)
H_FINE = 1e-6
WINDOW = 0.2
#: hydroservo's substeps per 1 ms tick in the convergence table: h = 1, 0.5, 0.2, 0.1, 0.05 ms
SUBSTEPS = (1, 2, 5, 10, 20)
K4 = CONFIGS / "sim_ch4_k4_2000.yaml"


#: the reference's log columns at every tick t_k
LOG = ("position", "velocity_true", "load_pressure", "valve_position", "command_applied", "command",
       "pressure_desired", "force_estimate", "gamma_hat")


@njit(cache=True, error_model="numpy", inline="always")
def _derivs(z, p, f, cp, bf, cc, cf, R, u_sat, lim, inv_eps, r, r_dot, dz, dxc):
    """d/dt of z = [plant x (6, x[5] = u_rl), controller xc] at one instant; returns
    (u, x3d, a_hat, gamma_hat) of the law."""
    x = z[:6]
    xv_c = detailed.spool(x, p, f)
    out = law_continuous(cp, bf, cc, cf, z[6:], x[0], x[1], x[2], xv_c, r, r_dot, dxc)
    u = min(max(out[0], -lim), lim)
    detailed.derivatives(x, min(max(x[5], -u_sat), u_sat), p, f, dz[:6])  # blocks 3-6 under u_a
    dz[5] = min(max((u - x[5]) * inv_eps, -R), R)                       # block 1, the limiter
    dz[6:] = dxc
    return u, out[4], out[3], out[16]


@njit(cache=True, error_model="numpy")
def _reference(z, p, f, cp, bf, cc, cf, R, u_sat, lim, eps, h, per_tick, rtab, rdtab, log):
    """Integrate z from t_0 over log.shape[0] ticks of per_tick RK4 steps h, logging LOG at every
    t_k (before that tick's steps); rtab/rdtab hold r, r' at t = i*h/2."""
    n = z.shape[0]
    k1, k2, k3, k4 = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    zs = np.zeros(n)
    dxc = np.zeros(n - 6)
    inv_eps = 1.0 / eps
    g_up, g_low = 6 + CT.g_up, 6 + CT.g_low
    for k in range(log.shape[0]):
        for j in range(per_tick):
            i0 = 2 * (k * per_tick + j)
            u, x3d, acc, g = _derivs(z, p, f, cp, bf, cc, cf, R, u_sat, lim, inv_eps, rtab[i0], rdtab[i0], k1, dxc)
            if j == 0:
                log[k, 0], log[k, 1], log[k, 2] = z[0], z[1], z[2]
                log[k, 3] = detailed.spool(z, p, f)
                log[k, 4], log[k, 5], log[k, 6] = min(max(z[5], -u_sat), u_sat), u, x3d
                log[k, 7] = cp[BS.k] * (z[0] - cp[BS.x_s]) + cp[BS.m] * acc  # F_est (MODEL.md §5)
                log[k, 8] = g
            for i in range(n):
                zs[i] = z[i] + 0.5 * h * k1[i]
            _derivs(zs, p, f, cp, bf, cc, cf, R, u_sat, lim, inv_eps, rtab[i0 + 1], rdtab[i0 + 1], k2, dxc)
            for i in range(n):
                zs[i] = z[i] + 0.5 * h * k2[i]
            _derivs(zs, p, f, cp, bf, cc, cf, R, u_sat, lim, inv_eps, rtab[i0 + 1], rdtab[i0 + 1], k3, dxc)
            for i in range(n):
                zs[i] = z[i] + h * k3[i]
            _derivs(zs, p, f, cp, bf, cc, cf, R, u_sat, lim, inv_eps, rtab[i0 + 2], rdtab[i0 + 2], k4, dxc)
            for i in range(n):
                z[i] += (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            detailed.constrain(z[:6], p, f)  # MODEL.md §2.2-2.3: pressure clamp, stroke limit, stick hold
            z[g_up] = min(max(z[g_up], cp[BS.g_lo]), cp[BS.g_hi])  # gamma_hat's projection
            z[g_low] = min(max(z[g_low], cp[BS.g_lo]), cp[BS.g_hi])


def reference_run(cfg, h: float = H_REF, eps: float = EPS) -> dict:
    """The reference's signals (LOG, t, reference) of a continuous-timing config at every tick,
    from hydroservo's own start: the plant's initial state and the controller's states after
    the first tick's step at t_0 (which starts the x4d' differentiator)."""
    ex = build(cfg)
    be, ctl = ex.backend, ex.controller
    y = be.sample(0)
    ctl.init(y)
    r0, rd0 = ex.reference_at(np.array([0.0]))
    ctl.step(0, y, float(r0[0]), float(rd0[0]))
    per_tick = int(round(cfg.T / h))
    assert abs(per_tick * h - cfg.T) < 1e-9 * cfg.T
    n = cfg.n_ticks
    rtab, rdtab = ex.reference_at(np.arange(2 * n * per_tick + 1) * (h / 2.0))
    z = np.concatenate([be.x, ctl._continuous.xc])
    log = np.zeros((n, len(LOG)))
    P = ex.params
    cl = ctl._continuous
    _reference(z, be.p, be.f, ctl.params, ctl.flags, cl.cc, cl.cf, P.rate_limit, P.u_sat, cfg.command_limit, eps, h,
               per_tick, np.ascontiguousarray(rtab, dtype=np.float64), np.ascontiguousarray(rdtab, dtype=np.float64),
               log)
    out = {name: log[:, i].copy() for i, name in enumerate(LOG)}
    t = np.arange(n) * cfg.T
    out.update(t=t, reference=ex.reference_at(t)[0], position_true=out["position"],
               load_pressure_true=out["load_pressure"], valve_position_true=out["valve_position"])
    return out


@lru_cache(maxsize=None)
def _hydroservo(path, *overrides):
    """(cfg, signals, metrics, verdict) of hydroservo's run, once per session."""
    cfg = load_config(path, list(overrides))
    res = simulate(cfg)
    d = res.as_dict()
    m, v = metrics.judge(d, cfg, res.status, res.reason)
    return cfg, d, m, v


@lru_cache(maxsize=None)
def _reference_stats(path):
    """(metrics, verdict) of the reference's 10 s run of a preset (h_ref = eps = 10 us)."""
    cfg = load_config(path, [])
    return metrics.judge(reference_run(cfg, H_REF, EPS), cfg)


@lru_cache(maxsize=None)
def _reference_window(path) -> dict:
    """The reference's signals over the first WINDOW seconds, its load pressure extrapolated to
    eps -> 0 from eps = H_FINE and 2*H_FINE; ``eps_change``: max |PL(eps) - PL(2 eps)| [Pa]."""
    cfg = load_config(path, [f"duration={WINDOW}"])
    fine = reference_run(cfg, H_FINE, H_FINE)
    coarse = reference_run(cfg, H_FINE, 2.0 * H_FINE)
    a, b = fine["load_pressure_true"], coarse["load_pressure_true"]
    return dict(fine, load_pressure_true=2.0 * a - b, eps_change=float(np.max(np.abs(a - b))))


def _deviation(path, substeps: int) -> float:
    """max |PL - PL_ref| [Pa] over the first WINDOW seconds at N substeps of the 1 ms tick."""
    ref = _reference_window(path)
    _, d, _, _ = _hydroservo(path, f"duration={WINDOW}", f"substeps={substeps}")
    return float(np.max(np.abs(d["load_pressure_true"] - ref["load_pressure_true"])))


def test_each_stage_sees_the_limiter_advanced_by_its_own_offset():
    """At a stage dt into its substep the valve is driven by u_rl0 + clip(u - u_rl0, -R dt, +R dt)
    (MODEL.md §2.2's rule over the stage's offset): u_rl0 itself at the first stage, the command
    once the limiter has caught up.  Read from the valve's acceleration at xv = xv' = 0:
    xv'' = wn2*K*u_a."""
    cfg = load_config(K4, ["duration=0.01"])
    ex = build(cfg)
    be, ctl = ex.backend, ex.controller
    ctl.init(be.sample(0))
    x = be.x.copy()
    x[3] = x[4] = 0.0
    P = ex.params
    R = P.rate_limit
    u_rl0 = x[5] - 3.0  # the limiter 3 V below the command: a step it ramps over in 3.75 ms
    dx, dxc = np.zeros(6), np.zeros(x.size + 2)
    cl = ctl._continuous
    stage = variant(continuous, plant=be.plant)._stage
    xc = cl.xc.copy()
    seen = []
    for dt in (0.0, 0.25e-3, 0.5e-3, 1e-3, 5e-3):
        u = stage(x, xc, be.p, be.f, ctl.params, ctl.flags, cl.cc, cl.cf, 30e5, 0.0, u_rl0, dt,
                  cfg.command_limit, dx, dxc)
        ua = dx[4] / (P.wn2 * P.K)
        want = min(max(u_rl0 + min(max(u - u_rl0, -R * dt), R * dt), -P.u_sat), P.u_sat)
        assert ua == pytest.approx(want, rel=1e-9, abs=1e-12)
        seen.append((u, ua))
    u = seen[0][0]
    assert abs(u - u_rl0) > R * 1e-3                     # the command is a step the limiter ramps over
    assert seen[0][1] == pytest.approx(u_rl0)            # the first stage: the limiter's state
    assert seen[2][1] == pytest.approx(u_rl0 + np.sign(u - u_rl0) * R * 0.5e-3)   # half a substep in
    assert seen[-1][1] == pytest.approx(u)               # caught up


def test_the_limiter_state_after_a_substep_moves_towards_the_command_at_its_end():
    """With one substep per tick the limiter's state at t_k+1 is MODEL.md §2.2's rule over T from
    its state at t_k towards the command at t_k+1 (the law at the substep's end state, which the
    run logs at t_k+1): u_rl(k+1) = u_rl(k) + clip(u(k+1) - u_rl(k), -R*T, +R*T).  So it ramps
    at R where the command jumps, and equals the command wherever it moves slower than R."""
    cfg, d, _, _ = _hydroservo(K4, "substeps=1")
    R, T = cfg.plant.parameters().rate_limit, cfg.T
    ua, u = d["command_applied"], d["command"]
    want = ua[:-1] + np.clip(u[1:] - ua[:-1], -R * T, R * T)
    np.testing.assert_allclose(ua[1:], want, rtol=0, atol=1e-9)
    bound = np.abs(u[1:] - ua[:-1]) > R * T
    assert 0.05 < bound.mean() < 0.95                     # both regimes occur in this run
    np.testing.assert_allclose(ua[1:][~bound], u[1:][~bound], rtol=0, atol=1e-9)


@pytest.mark.slow
def test_continuous_timing_converges_to_the_reference_in_the_step():
    """sim_ch4_k4_2000's first 0.2 s from the operating point: the command starts with a step
    the limiter ramps over at R and the oscillation grows into the limit cycle.  The load
    pressure's deviation from the reference falls with h much faster than first order
    (measured 0.17, 0.014, 0.008, 0.0004, 0.00017 bar at h = 1, 0.5, 0.2, 0.1, 0.05 ms; the
    limiter applied at its end-of-substep value at every stage falls at first order: 0.97,
    0.54, 0.28, 0.17, 0.096 bar), down to the reference's own error."""
    ref = _reference_window(K4)
    rate = np.abs(np.diff(ref["command_applied"])) / 1e-3
    assert rate.max() == pytest.approx(800.0, rel=1e-6)   # the limiter is rate-bound in the window
    dev = [_deviation(K4, n) for n in SUBSTEPS]
    assert all(a > b for a, b in zip(dev, dev[1:])), dev
    assert dev[0] > 100.0 * dev[3], dev                   # 1 ms -> 0.1 ms: second order or better
    assert dev[0] < 0.1 * 8e5, dev                        # within 10 % of the 8 bar amplitude at 1 ms
    assert dev[-1] < 1e-4 * 8e5, dev                      # and 1e-4 of it at 0.05 ms
    assert ref["eps_change"] > 10.0 * dev[-1]             # so the extrapolation in eps is needed


@pytest.mark.slow
def test_sim_ch4_k4_2000_limit_cycles_at_every_step_as_the_reference_does():
    """Thesis Fig. 4.7: k4 = 2000 is unstable.  hydroservo says limit_cycle from the thesis's own
    1 ms step (substeps=1) down, and the limit cycle's RMS error approaches the reference's
    (measured 249, 367, 422, 428, 435 % against 441 %)."""
    mr, vr = _reference_stats(K4)
    assert vr.verdict == "limit_cycle"
    ref_rms = mr["rms_error_pct"][0]
    assert 400.0 < ref_rms < 480.0
    rms = []
    for n in SUBSTEPS:
        _, _, m, v = _hydroservo(K4, f"substeps={n}")
        assert v.verdict == "limit_cycle", (n, v.reason)
        assert 50.0 < m["oscillation_frequency"][0] < 150.0
        rms.append(m["rms_error_pct"][0])
    assert rms[0] > 100.0, rms
    assert all(abs(r - ref_rms) < 0.05 * ref_rms for r in rms[2:]), (rms, ref_rms)   # h <= 0.2 ms: within 5 %
    assert abs(rms[-1] - ref_rms) < 0.02 * ref_rms, (rms, ref_rms)                  # 0.05 ms: within 2 %


def convergence_table() -> str:
    """The table of docs/model.md: per substep, hydroservo's verdict and numbers on the 10 s
    sim_ch4_k4_2000 and its deviation from the reference over the first 0.2 s; the reference last."""
    head = ("| h (substeps) | verdict | RMS err % | oscillation Hz | command saturated | "
            f"max abs(PL - PL_ref), first {WINDOW:g} s |")
    rows = [head, "|---|---|---|---|---|---|"]
    for n in SUBSTEPS:
        _, _, m, v = _hydroservo(K4, f"substeps={n}")
        rows.append(f"| {1.0 / n:g} ms ({n}) | {v.verdict} | {m['rms_error_pct'][0]:.0f} | "
                    f"{m['oscillation_frequency'][0]:.1f} | {100 * m['saturated_fraction'][0]:.0f} % | "
                    f"{_deviation(K4, n) / 1e5:.2g} bar |")
    m, v = _reference_stats(K4)
    rows.append(f"| reference ({H_REF * 1e3:g} ms, eps {EPS * 1e3:g} ms) | {v.verdict} | {m['rms_error_pct'][0]:.0f} | "
                f"{m['oscillation_frequency'][0]:.1f} | {100 * m['saturated_fraction'][0]:.0f} % | – |")
    return "\n".join(rows)


#: the continuous-timing presets of the README's table
FAMILY = ("sim_ch4_pressure_tracking", "sim_ch4_k3_2000", "sim_ch4_k4_2000", "sim_ch6_force_tracking_1hz",
          "sim_ch6_force_tracking_2hz")


def family_table() -> str:
    """The README's table: per continuous-timing preset, the verdict and RMS error at each
    substep and the reference's."""
    rows = ["| preset | " + " | ".join(f"{1.0 / n:g} ms" for n in SUBSTEPS) + " | reference |",
            "|---" * (len(SUBSTEPS) + 2) + "|"]
    for name in FAMILY:
        path = CONFIGS / f"{name}.yaml"
        cells = []
        for n in SUBSTEPS:
            _, _, m, v = _hydroservo(path, f"substeps={n}")
            cells.append(f"{v.verdict} {m['rms_error_pct'][0]:.3g}")
        m, v = _reference_stats(path)
        cells.append(f"{v.verdict} {m['rms_error_pct'][0]:.3g}")
        rows.append(f"| `{name}` | " + " | ".join(cells) + " |")
    return "\n".join(rows)


if __name__ == "__main__":
    print(family_table() if sys.argv[1:] == ["--family"] else convergence_table())
    sys.exit(0)
