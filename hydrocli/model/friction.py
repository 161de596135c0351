"""Karnopp stick-slip + Stribeck + viscous friction (MODEL.md §2.3, thesis §2.1, Fig. 2.2).

    stick band |x2| < v_stick:   Ff = clip(F_ext, -Fs_neg, +Fs_pos)
    slip:                        Ff = Fc(x2) + (f_str*x2 if |x2| < v_str else f_v*x2)
                                 Fc = +Fk_pos if x2 > 0 else -Fk_neg

``F_ext`` is every other force on the piston (pressure, spring, offset), so in
the stick band friction balances it up to breakaway.  The stick *hold* (setting
x2 = 0 after a substep) is applied by ``hydrocli.model.plants.detailed.constrain``.
All forces in N, velocities in m/s.
"""

from __future__ import annotations

import numpy as np

from hydrocli.core.jit import njit


@njit(cache=True, error_model="numpy")
def friction_force(x2, F_ext, Fs_pos, Fs_neg, Fk_pos, Fk_neg, f_str, v_str, f_v, v_stick):
    """Friction force Ff [N] on the piston at velocity x2 [m/s] under applied force F_ext [N]."""
    if abs(x2) < v_stick:
        if F_ext > Fs_pos:
            return Fs_pos
        if F_ext < -Fs_neg:
            return -Fs_neg
        return F_ext
    Fc = Fk_pos if x2 > 0.0 else -Fk_neg
    if abs(x2) < v_str:
        return Fc + f_str * x2
    return Fc + f_v * x2


@njit(cache=True, error_model="numpy")
def holds_stick(x2, F_ext, Fs_pos, Fs_neg, v_stick):
    """True when the piston is in the stick band and the applied force is within breakaway."""
    return abs(x2) < v_stick and -Fs_neg <= F_ext <= Fs_pos


def friction_curve(v, params, F_ext=0.0):
    """Vectorised friction-velocity relation for plots and tests: Ff [N] at each v [m/s].

    In the stick band the value depends on ``F_ext``; the default 0 draws the
    curve through the origin, as in thesis Fig. 2.2.
    """
    p = params
    v = np.asarray(v, dtype=float)
    out = np.empty_like(v)
    for i, vi in enumerate(v.flat):
        out.flat[i] = friction_force(float(vi), float(F_ext), p.Fs_pos, p.Fs_neg, p.Fk_pos,
                                     p.Fk_neg, p.f_str, p.v_str, p.f_v, p.v_stick)
    return out


@njit(cache=True, error_model="numpy")
def friction_regime(x2, F_ext, Fs_pos, Fs_neg, v_str, v_stick):
    """Which branch of ``friction_force`` applies, as a small integer (0 stuck within breakaway,
    1/2 stick band pushed beyond breakaway +/-, 3/4 Stribeck slip +/-, 5/6 viscous slip +/-).

    Ff is discontinuous (or its slope is) where the branch changes: an integrator step that
    crosses a branch is where RK4 loses its order (hydrocli.model.plants.adaptive refines it)."""
    if abs(x2) < v_stick:
        if F_ext > Fs_pos:
            return 1
        if F_ext < -Fs_neg:
            return 2
        return 0
    if abs(x2) < v_str:
        return 3 if x2 > 0.0 else 4
    return 5 if x2 > 0.0 else 6
