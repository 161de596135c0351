"""A plant that exists only for tests/test_plant_registry.py: the reduced model of eq. 2.3 with
its orifice linearised about PL = 0 (flow gamma*sqrt(Ps)*x4 in both directions), which makes the
whole plant linear, x' = A x + B u, so a run of it can be checked against the exact step map.

    x1' = x2
    x2' = (-k*x1 - b*x2 + A*x3) / m
    x3' = -alpha*x2 - beta*x3 + gamma*sqrt(Ps)*x4
    x4' = (-x4 + K*u) / tau

It is a plant module as hydrocli.model.plants documents one: its layouts ``P`` and ``F``,
``pack`` by name, and every kernel of hydrocli.model.plants.KERNELS with that signature.  Nothing
in hydrocli names it; the test registers it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hydrocli.model.layout import layout, pack as pack_floats, pack_flags
from hydrocli.model.params import PlantParams

P = layout("LinearOrificeParams", ("m", "k", "A", "b", "Ps", "Ch", "Ctp", "Cv", "K", "tau"))
F = layout("LinearOrificeFlags", ())


def pack(params: PlantParams, valve: str = "second_order", spring: str = "linear") -> tuple[np.ndarray, np.ndarray]:
    return pack_floats(P, {n: getattr(params, n) for n in P._fields}), pack_flags(F, {})


def matrices(params: PlantParams) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of x' = A x + B u over the states (x1, x2, x3, x4), for the test's exact step map."""
    m, k, A, b, Ch = params.m, params.k, params.A, params.b, params.Ch
    a = np.array([[0.0, 1.0, 0.0, 0.0],
                  [-k / m, -b / m, A / m, 0.0],
                  [0.0, -A / Ch, -params.Ctp / Ch, params.Cv / Ch * math.sqrt(params.Ps)],
                  [0.0, 0.0, 0.0, -1.0 / params.tau]])
    return a, np.array([0.0, 0.0, 0.0, params.K / params.tau])


@njit(cache=False, error_model="numpy", inline="always")
def limited_input(u_rl, u, p, f, h):
    return u, u


@njit(cache=False, error_model="numpy", inline="always")
def input_stage(x, u, p, f, h):
    x[5] = u
    return u


@njit(cache=False, error_model="numpy", inline="always")
def derivatives(x, u, p, f, dx):
    Ch = p[P.Ch]
    dx[0] = x[1]
    dx[1] = (-p[P.k] * x[0] - p[P.b] * x[1] + p[P.A] * x[2]) / p[P.m]
    dx[2] = (-p[P.A] * x[1] - p[P.Ctp] * x[2] + p[P.Cv] * math.sqrt(p[P.Ps]) * x[3]) / Ch
    dx[3] = (-x[3] + p[P.K] * u) / p[P.tau]
    dx[4] = 0.0
    dx[5] = 0.0


@njit(cache=False, error_model="numpy")
def outputs(x, p, f, out):
    out[0] = p[P.b] * x[1]
    out[1] = p[P.A] * x[2] - out[0]
    out[2] = p[P.Cv] * math.sqrt(p[P.Ps]) * x[3]
    out[3] = p[P.k] * x[0]


@njit(cache=False, error_model="numpy")
def regime(x, p, f):
    return 0


@njit(cache=False, error_model="numpy", inline="always")
def constrain(x, p, f):
    return


@njit(cache=False, error_model="numpy", inline="always")
def spool(x, p, f):
    return x[3]


@njit(cache=False, error_model="numpy")
def ramp_time(x, u, p, f):
    return 0.0


@njit(cache=False, error_model="numpy", inline="always")
def command_applied(x, p, f):
    return x[5]
