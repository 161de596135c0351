"""Backstepping and adaptive backstepping (thesis ch. 3-6): MODEL.md §5 laws, §7 numbers."""

from __future__ import annotations

import numpy as np
import pytest

from hydrocli.judge import metrics
from hydrocli.config import load_config
from hydrocli.model.controllers.backstepping import friction_feedforward
from hydrocli.run.runner import execute, simulate
from hydrocli.storage import load_signals


def _run(config: str, *overrides: str):
    cfg = load_config(config, list(overrides))
    res = simulate(cfg)
    return cfg, res, res.as_dict(), metrics.evaluate(res.as_dict(), cfg)[0]


def test_reduced_backstepping_pressure_error_below_one_percent():
    # MODEL.md §7: about 0.7 % of the 8 bar amplitude after 2 s
    cfg, res, d, m = _run("configs/reduced_backstepping.yaml")
    assert res.status == "complete"
    assert 0.3 < m["rms_error_pct"][0] < 1.0
    assert m["stable"][0] == 1.0
    assert abs(m["phase_lag"][0]) < 1.0  # deg: near-perfect tracking on the design model


@pytest.mark.parametrize("rho", [1e-7, 2.5e-7, 6.4e-7])
def test_reduced_adaptive_gamma_hat_converges_within_one_percent(rho):
    # MODEL.md §7: from gamma_hat(0) = 0.5 gamma, within 1 % after 1 s and staying there
    cfg, res, d, m = _run("configs/reduced_adaptive.yaml", f"controller.adaptation.rho_gamma_over_rho3={rho}")
    gamma = cfg.plant.parameters().gamma
    g = d["gamma_hat"] / gamma
    assert g[0] == pytest.approx(0.5)
    after = d["t"] >= 1.0
    assert np.max(np.abs(g[after] - 1.0)) < 0.01
    assert m["gamma_hat_ratio"][0] == pytest.approx(1.0, abs=0.01)
    assert m["gamma_hat_p2p_pct"][0] < 0.8  # thesis: bouncing within 0.8 %
    assert m["rms_error_pct"][0] < 1.0
    assert m["stable"][0] == 1.0


def test_reduced_adaptive_too_fast_adaptation_is_reported_unstable(tmp_path):
    # MODEL.md §7: rho_gamma/rho3 = 1e-8 goes unstable; reported, not a crash
    cfg = load_config("configs/reduced_adaptive.yaml", ["controller.adaptation.rho_gamma_over_rho3=1e-8"])
    out = execute(cfg, tmp_path)
    assert out.metrics["stable"][0] == 0.0
    assert out.verdict == "hit_limit"
    assert out.verdict_reason.startswith("gamma_hat on its projection bound")
    sig, units, attrs = load_signals(out.path)
    assert attrs["stability"] == out.stability == "hit_limit: " + out.verdict_reason
    assert (attrs["verdict"], attrs["verdict_reason"]) == (out.verdict, out.verdict_reason)
    assert attrs["status"] in ("complete", "failed")


def test_adaptive_without_adaptation_equals_backstepping_bit_for_bit():
    ov = ["duration=2", "controller.adaptation.gamma0=1.0", "controller.adaptation.rho_gamma_over_rho3=1e300"]
    _, _, a, _ = _run("configs/reduced_adaptive.yaml", *ov)
    _, _, b, _ = _run("configs/reduced_backstepping.yaml", "duration=2")
    for name in ("command", "load_pressure", "valve_desired", "e3", "e4", "lyapunov"):
        assert np.array_equal(a[name], b[name]), name


def test_terms_of_u_sum_to_the_command():
    _, _, d, _ = _run("configs/rig_ch4_pressure_tracking.yaml", "duration=2")
    u = d["u_term_x4_tau"] + d["u_term_x4d_dot"] + d["u_term_k4e4"] + d["u_term_cross"]
    free = np.abs(u) < 9.95  # not clipped by the command limit
    assert free.mean() > 0.9
    np.testing.assert_allclose(d["command"][free], u[free], rtol=1e-12, atol=1e-12)


def test_lyapunov_decreases_on_the_design_model():
    # constant 30 bar from rest: V1 falls by orders of magnitude.  (Not monotonically: the
    # start-up step saturates u, and x4d' is an LPD estimate, so the continuous-time rate
    # -(rho3 k3 e3^2 + rho4 k4 e4^2) does not hold tick by tick in the sampled loop.)
    _, _, d, _ = _run("configs/reduced_backstepping.yaml", "duration=0.5", "metrics.settle_time=0",
                      "reference.kind=constant")
    V = d["lyapunov"]
    assert V[0] > 0
    assert V[-1] < 1e-4 * V[0]  # measured 3.2e-5: a 0.1 um valve-error floor of the sampled loop
    k = np.searchsorted(d["t"], 0.1)
    assert V[k] < 5e-2 * V[0]  # measured 1.45e-2 at 0.1 s


def test_lyapunov_terms_sum_to_v1_over_rho4():
    cfg, _, d, _ = _run("configs/reduced_backstepping.yaml", "duration=0.5")
    r34 = cfg.controller.gains.rho3_over_rho4
    np.testing.assert_allclose(d["lyapunov_e3_term"], 0.5 * r34 * d["e3"] ** 2, rtol=1e-12)
    np.testing.assert_allclose(d["lyapunov_e4_term"], 0.5 * d["e4"] ** 2, rtol=1e-12)
    np.testing.assert_allclose(d["lyapunov"], d["lyapunov_e3_term"] + d["lyapunov_e4_term"], rtol=1e-12)


def test_friction_feedforward_is_the_c_code_nlalgorithm():
    assert friction_feedforward(0.05, 199.0, -1144.0, 131.0, 0.1)[0] == pytest.approx(199 - 1144 * 0.05)
    assert friction_feedforward(-0.05, 199.0, -1144.0, 131.0, 0.1)[0] == pytest.approx(-199 + 1144 * 0.05)
    assert friction_feedforward(0.2, 199.0, -1144.0, 131.0, 0.1) == (131.0, 0.0)
    assert friction_feedforward(-0.2, 199.0, -1144.0, 131.0, 0.1)[0] == -131.0
    assert friction_feedforward(0.0, 199.0, -1144.0, 131.0, 0.1)[0] == 0.0


def test_desired_pressure_pressure_and_force_tracking():
    cfg, _, d, _ = _run("configs/rig_ch4_pressure_tracking.yaml", "duration=1")
    A = cfg.controller.model.A
    np.testing.assert_allclose(d["pressure_desired"], d["reference"] + d["friction_estimate"] / A, rtol=1e-12)
    # force_feedback: pressure tracks PL towards (F_ref + Ff_hat)/A
    cfg, _, d, _ = _run("configs/rig_ch6_force_tracking_1hz.yaml", "duration=1", "metrics.settle_time=0",
                        "controller.force_feedback=pressure")
    m = cfg.controller.model
    np.testing.assert_allclose(d["pressure_desired"], (d["reference"] + d["friction_estimate"]) / m.A, rtol=1e-12)
    np.testing.assert_allclose(d["e3"], d["pressure_estimate"] - d["pressure_desired"], rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(d["force_estimate"],
                               m.k * d["position"] + m.m * d["acceleration_estimate"], rtol=1e-12)


def test_force_estimate_feedback_tracks_f_est_without_feedforward():
    # MODEL.md §5: x3c = F_est/A, e3 = x3c - F_ref/A, x3d' = F_ref'/A, no friction feed-forward
    cfg, _, d, _ = _run("configs/rig_ch6_force_tracking_1hz.yaml", "duration=1", "metrics.settle_time=0")
    assert cfg.controller.force_feedback == "estimate"
    A = cfg.controller.model.A
    np.testing.assert_allclose(d["pressure_desired"], d["reference"] / A, rtol=1e-12)
    np.testing.assert_allclose(d["pressure_desired_rate"], d["reference_rate"] / A, rtol=1e-12)
    np.testing.assert_allclose(d["e3"], (d["force_estimate"] - d["reference"]) / A, rtol=1e-9, atol=1e-6)
    assert np.all(d["friction_estimate"] == 0.0)


def test_feedforward_with_estimate_feedback_is_refused():
    from hydrocli.config import ConfigError

    with pytest.raises(ConfigError, match="friction_feedforward: not used with force_feedback: estimate"):
        _run("configs/rig_ch6_force_tracking_1hz.yaml", "controller.friction_feedforward.enabled=true")


def test_directional_estimates_adapt_only_in_their_direction():
    cfg, _, d, _ = _run("configs/reduced_adaptive.yaml", "duration=3", "controller.adaptation.directional=true",
                        "reference.offset=0", "reference.amplitude=10e5")
    up, lo, x4 = d["gamma_hat_upper"], d["gamma_hat_lower"], d["valve_position"]
    moved_up = np.diff(up) != 0
    moved_lo = np.diff(lo) != 0
    assert moved_up.any() and moved_lo.any()
    # the estimate adapted at tick k is chosen by the sign of x4 measured at tick k
    assert np.all(x4[:-1][moved_up] >= 0)
    assert np.all(x4[:-1][moved_lo] < 0)
    active = np.where(x4 >= 0, up, lo)
    np.testing.assert_array_equal(d["gamma_hat"], active)


def test_projection_keeps_gamma_hat_in_bounds():
    cfg, _, d, _ = _run("configs/reduced_adaptive.yaml", "duration=2", "controller.adaptation.rho_gamma_over_rho3=1e-8",
                        "controller.adaptation.gamma_min=0.25", "controller.adaptation.gamma_max=4")
    g = d["gamma_hat"] / cfg.plant.parameters().gamma
    assert g.min() >= 0.25 - 1e-12 and g.max() <= 4 + 1e-12
    assert np.isclose(g.min(), 0.25) or np.isclose(g.max(), 4.0)  # the bound is reached and held


def test_supervisor_switch_is_bumpless():
    cfg, _, d, _ = _run("configs/rig_ch6_force_tracking_prephase.yaml", "duration=3", "metrics.settle_time=2.5")
    ph = d["phase"]
    assert ph[0] == 0.0
    k = int(np.argmax(ph == 1.0))
    assert 0 < k <= round(cfg.controller.supervisor.timeout * cfg.rate)
    assert np.all(ph[k:] == 1.0)
    # pre-phase law: u = gain*(target - x1) clipped, on the measured position
    sv = cfg.controller.supervisor
    pre = np.clip(sv.gain * (sv.target - d["position"][:k]), -sv.limit, sv.limit)
    np.testing.assert_allclose(d["command"][:k], pre, rtol=1e-12)
    # x4d' starts from zero at the switch (no derivative kick): the command's step is the
    # law's proportional part on the error left by the pre-phase (here it timed out short of the
    # target, friction holding the piston at 55.9 mm: F_est 120 N below F_ref), about 1 V
    assert d["valve_desired_rate"][k] == 0.0 and d["u_term_x4d_dot"][k] == 0.0
    assert abs(d["command"][k] - d["command"][k - 1]) < 1.5


def test_true_velocity_is_the_plant_velocity():
    _, _, d, _ = _run("configs/reduced_backstepping.yaml", "duration=0.5")
    np.testing.assert_array_equal(d["velocity_estimate"], d["velocity_true"])


def test_standalone_controller_keeps_time_without_a_log():
    # without begin() the internals go to row 0, but k still counts model time:
    # the supervisor's timeout fires at k*T = timeout
    from hydrocli.run.runner import build

    cfg = load_config("configs/rig_ch6_force_tracking_prephase.yaml", ["duration=3", "metrics.settle_time=2.5",
                                                                    "controller.supervisor.target=1.0"])
    ex = build(cfg)
    ctl = ex.controller
    y = np.array([0.0, 0.0, 0.0, 0.0])
    ctl.init(y)
    timeout_tick = round(cfg.controller.supervisor.timeout * cfg.rate)
    for k in range(timeout_tick):
        ctl.step(k, y, 1013.0, 0.0)
        assert ctl.out[ctl.signals.index(("phase", "1", "0: supervisor position regulation, 1: tracking"))] == 0.0
    ctl.step(timeout_tick, y, 1013.0, 0.0)
    assert ctl.out[[s[0] for s in ctl.signals].index("phase")] == 1.0
