"""Plant models (config ``plant.model``): ``reduced`` (eq. 2.3) and ``detailed`` (Fig. 2.4).

A plant is a module that declares itself once: its parameter layout ``P`` (float64) and option
flags ``F`` (int64), ``pack(params, valve, spring) -> (p, f)`` by name, and the plant kernels of
``KERNELS``, each with that fixed signature.  The integrator, the sim backend and the continuous
closed loop are generic over the plant (hydrocli.core.kernels.variant): they call
``plant.derivatives`` and the others directly, never a branch on a plant code.  A new plant is
its own module and one entry in ``PLANTS``.
"""

from hydrocli.model.layout import PartSpec
from hydrocli.model.plants import detailed, reduced
from hydrocli.model.plants.integrator import N_STATE, X

#: config plant.model -> the plant module
PLANTS = {"reduced": reduced, "detailed": detailed}

#: the plant kernels every plant module defines, with their parameters: x the state (``X``),
#: p and f the plant's parameters and flags, u a command and ua the input stage's output [V],
#: h a substep [s], dx and out arrays written
KERNELS = {
    "limited_input": ("u_rl", "u", "p", "f", "h"),   # (input-stage state after h, ua), no side effect
    "input_stage": ("x", "u", "p", "f", "h"),        # ua, advancing the input stage's state in x
    "derivatives": ("x", "u", "p", "f", "dx"),       # x' under ua held (the name u: the applied input)
    "constrain": ("x", "p", "f"),                    # after each substep
    "outputs": ("x", "p", "f", "out"),               # [friction N, force N, flow m^3/s, spring force N]
    "spool": ("x", "p", "f"),                        # the spool position seen downstream [m]
    "command_applied": ("x", "p", "f"),              # what the valve sees at x [V]
    "regime": ("x", "p", "f"),                       # the branch code (hydrocli.model.plants.adaptive)
    "ramp_time": ("x", "u", "p", "f"),               # the input stage's ramp toward u [s]
}


def spec(name: str) -> PartSpec:
    """The plant ``name``'s part spec: its layouts and kernels by role."""
    m = PLANTS[name]
    return PartSpec(name=name, params=m.P, flags=m.F, state=X,
                    kernels={role: getattr(m, role) for role in KERNELS}, signatures=KERNELS)


def pack(model: str, params, valve: str = "second_order", spring: str = "linear"):
    """(p, f): the parameter vector and the option flags of the model's kernels."""
    return PLANTS[model].pack(params, valve, spring)


__all__ = ["KERNELS", "N_STATE", "PLANTS", "X", "pack", "spec", "detailed", "reduced"]
