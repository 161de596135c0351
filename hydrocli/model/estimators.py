"""Streaming estimators of the thesis C code (Appendix A), MODEL.md §4.

Every filter keeps its state in an explicit array: ``*_init(state, first_sample)``
sets a bumpless start, ``*_step(state, x, ...)`` returns the output and updates
the state in place.  The arrays can be copied, stored or reset by the owner.

* Low-pass differentiator (LPD) ``a s/(s + a)``, ZOH-discretised:
  ``y_k = exp(-a T) y_{k-1} + a (x_k - x_{k-1})``.  With a = 70 rad/s and
  T = 1 ms the pole is 0.93239381990595, as in the C code.
* 3-tap median of ``(s_k, s_{k-4}, s_{k-8})`` over the LPD output.
* Butterworth low-pass of order 3, 10 Hz at 1 kHz (the coefficients of
  ``scipy.signal.butter(3, 0.02)``, designed without scipy), direct form I as in the C code.

* Model-based velocity observer (``velocity.estimator: observer``): a steady-state Kalman
  filter on the position with the measured load pressure as the force input, designed at
  config time from the controller's model (``kalman_design``), current (filter) form, then two
  Butterworth roll-offs: x2_hat through ``output_cutoff`` (by default the LPD's corner) and
  a_hat as the LPD of the velocity through ``acceleration_cutoff`` (20 rad/s).  The roll-offs
  are what make it win in the loop: the law's alpha*x2 and F_est = k*x1 + m*a_hat must not
  see the ~72 Hz oscillation / 842 rad/s hydraulic mode, which a wide-band velocity (even the
  true one) feeds back; inside their band the observer's estimate has less noise and lag than
  the LPD's (README "The velocity observer").

``Observer`` chains them into the estimate vector the controllers read:
``z = [x1 m, x2_hat m/s, x3_hat Pa, x4 m, a_hat m/s^2]``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from hydrocli.core.jit import njit
from hydrocli.model.layout import layout, pack_flags

# ---------------------------------------------------------------- LPD


def lpd_coefficients(cutoff: float, T: float) -> tuple[float, float]:
    """(pole, gain) of the ZOH-discretised LPD ``cutoff*s/(s + cutoff)`` at period T [s]."""
    return math.exp(-cutoff * T), float(cutoff)


@njit(cache=True)
def lpd_init(state, x0):
    """Bumpless start at rest: previous input x0, previous output 0.  state = [x_prev, y_prev]."""
    state[0] = x0
    state[1] = 0.0


@njit(cache=True)
def lpd_step(state, x, pole, gain):
    """y_k = pole*y_{k-1} + gain*(x_k - x_{k-1})."""
    y = pole * state[1] + gain * (x - state[0])
    state[0] = x
    state[1] = y
    return y


# ---------------------------------------------------------------- median

MEDIAN_LEN = 9  # ring of s_k ... s_{k-8}


@njit(cache=True)
def median3(a, b, c):
    """Median of three values."""
    if a > b:
        a, b = b, a
    if b > c:
        b = c
    return a if a > b else b


@njit(cache=True)
def median_init(state, s0):
    """state = [index, ring of 9]; filled with s0 so the first outputs equal s0 (bumpless)."""
    state[0] = 0.0
    for i in range(MEDIAN_LEN):
        state[1 + i] = s0


@njit(cache=True)
def median_step(state, s):
    """Median of (s_k, s_{k-4}, s_{k-8}) with the ring buffer in ``state``."""
    idx = int(state[0])
    state[1 + idx] = s
    s4 = state[1 + (idx - 4) % MEDIAN_LEN]
    s8 = state[1 + (idx - 8) % MEDIAN_LEN]
    state[0] = float((idx + 1) % MEDIAN_LEN)
    return median3(s, s4, s8)


# ---------------------------------------------------------------- Butterworth


def butter_coefficients(order: int, cutoff_hz: float, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of a digital Butterworth low-pass; 3rd order 10 Hz at 1 kHz is the C code's
    (``_butter``'s, remembered per (order, cutoff, rate): copies, the caller may change them)."""
    b, a = _butter(int(order), float(cutoff_hz), float(rate))
    return b.copy(), a.copy()


@functools.lru_cache(maxsize=64)
def _butter(order: int, cutoff_hz: float, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of a digital Butterworth low-pass, computed.

    The bilinear transform of the analog prototype, in closed form and in numpy (importing
    ``scipy.signal`` costs about a second at start-up): the prototype's poles
    p_m = -exp(j*pi*m/(2n)), m = -n+1, -n+3, ..., n-1, scaled to the prewarped corner
    w = 4*tan(pi*Wn/2) (Wn = 2*cutoff/rate, sample rate normalised to 2), mapped by
    z = (4 + p)/(4 - p); the n zeros at s = inf go to z = -1, and the gain is
    w^n / prod(4 - p).  Each step is the one ``scipy.signal.butter(n, Wn)`` takes, in the
    same order, so the coefficients are the same to the last bit (tests/test_estimators.py).
    """
    Wn = 2.0 * cutoff_hz / rate
    if not 0.0 < Wn < 1.0:
        raise ValueError(f"cutoff {cutoff_hz:g} Hz: must be between 0 and half the rate ({rate / 2:g} Hz)")
    m = np.arange(-order + 1, order, 2, dtype=np.float64)
    warped = 2 * 2.0 * np.tan(np.pi * Wn / 2.0)
    p = warped * -np.exp(1j * np.pi * m / (2 * order))
    k = 1.0 * warped ** order * np.real(1.0 / np.prod(4.0 - p))
    pz = (4.0 + p) / (4.0 - p)
    a = np.ones(1, dtype=np.complex128)
    for r in pz:
        a = np.convolve(a, np.array([1.0 + 0j, -r]))
    b = np.ones(1)
    for _ in range(order):
        b = np.convolve(b, np.array([1.0, 1.0]))
    return np.ascontiguousarray(k * b, dtype=np.float64), np.ascontiguousarray(np.real(a), dtype=np.float64)


@njit(cache=True)
def iir_init(state, x0, b, a):
    """Steady state for a constant input x0 (bumpless): past inputs x0, past outputs x0*H(1)."""
    n = b.shape[0] - 1
    dc = 0.0
    den = 0.0
    for i in range(n + 1):
        dc += b[i]
        den += a[i]
    y0 = x0 * dc / den
    for i in range(n):
        state[i] = x0
        state[n + i] = y0


@njit(cache=True)
def iir_step(state, x, b, a):
    """Direct form I: y_k = sum b_i x_{k-i} - sum_{i>=1} a_i y_{k-i} (a_0 = 1).

    state = [x_{k-1} .. x_{k-n}, y_{k-1} .. y_{k-n}].
    """
    n = b.shape[0] - 1
    y = b[0] * x
    for i in range(n):
        y += b[i + 1] * state[i] - a[i + 1] * state[n + i]
    for i in range(n - 1, 0, -1):
        state[i] = state[i - 1]
        state[n + i] = state[n + i - 1]
    state[0] = x
    state[n] = y
    return y


# ---------------------------------------------------------------- observer

# ---------------------------------------------------------------- Kalman observer


@dataclass(frozen=True)
class KalmanDesign:
    """Steady-state Kalman filter for s = [x1 m, x2 m/s, d N] (d: the unmodelled force,
    friction and offset, as a random walk), discretised with a ZOH at T::

        x1' = x2,   x2' = (A*PL - k*(x1 - x_s) + d)/m,   d' = w,   y = x1 + v

    with E[w^2] = force_walk^2 [N^2/s] and E[v^2] = position_noise^2 [m^2].  Current-form
    update at tick k: s_k = s_k^- + L*(y_k - s_k^-[0]), then s_{k+1}^- = Ad s_k + Bd PL_k.
    """

    Ad: np.ndarray   # (3, 3)
    Bd: np.ndarray   # (3,)  per Pa of load pressure
    L: np.ndarray    # (3,)  [1, 1/s, N/m]
    poles: np.ndarray  # closed-loop estimator poles (z-plane), |.| < 1

    UNITS = ("1", "1/s", "N/m")


def kalman_design(m: float, k: float, A: float, T: float, position_noise: float,
                  force_walk: float) -> KalmanDesign:
    """Design the steady-state gain with scipy (``solve_discrete_are``); see ``KalmanDesign``."""
    from scipy.linalg import expm, solve_discrete_are

    Ac = np.array([[0.0, 1.0, 0.0], [-k / m, 0.0, 1.0 / m], [0.0, 0.0, 0.0]])
    Bc = np.array([[0.0], [A / m], [0.0]])
    Gc = np.array([[0.0], [0.0], [1.0]])
    n = 3
    # ZOH of the input, Van Loan for the process noise
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n:] = Ac * T, Bc * T
    E = expm(M)
    Ad, Bd = E[:n, :n], E[:n, n]
    V = np.zeros((2 * n, 2 * n))
    V[:n, :n], V[:n, n:], V[n:, n:] = -Ac.T * T, Gc @ Gc.T * (force_walk ** 2) * T, Ac * T
    EV = expm(V)
    Qd = EV[n:, n:].T @ EV[:n, n:]
    Qd = 0.5 * (Qd + Qd.T)
    C = np.array([[1.0, 0.0, 0.0]])
    R = np.array([[position_noise ** 2]])
    P = solve_discrete_are(Ad.T, C.T, Qd, R)
    L = (P @ C.T / (C @ P @ C.T + R)[0, 0])[:, 0]
    poles = np.linalg.eigvals(Ad - Ad @ np.outer(L, C[0]))
    return KalmanDesign(Ad=Ad, Bd=Bd, L=L, poles=poles)


@njit(cache=True)
def kalman_init(ks, x1, PL, A, k, x_s):
    """Bumpless start at rest: s^- = [x1, 0, d] with d balancing the measured forces."""
    ks[0] = x1
    ks[1] = 0.0
    ks[2] = k * (x1 - x_s) - A * PL


@njit(cache=True)
def kalman_step(ks, x1, PL, Ad, Bd, L):
    """Correct with the position y = x1, predict the next tick; returns the corrected state's
    velocity and unmodelled force (x2_hat m/s, d_hat N).  PL is the force input held over
    the next tick (ZOH), in Pa.

    Ad is row-major flat (9,), Bd and L are (3,)."""
    innov = x1 - ks[0]
    s0 = ks[0] + L[0] * innov
    s1 = ks[1] + L[1] * innov
    s2 = ks[2] + L[2] * innov
    for i in range(3):
        ks[i] = Ad[3 * i] * s0 + Ad[3 * i + 1] * s1 + Ad[3 * i + 2] * s2 + Bd[i] * PL
    return s1, s2


# ---------------------------------------------------------------- observer

#: observer parameter vector: LPD, median, velocity source, pressure filter (b, a), Kalman (Ad, Bd, L, A, k, x_s)
OP = layout("ObserverParams", ("pole", "gain",
                                "b0", "b1", "b2", "b3", "a0", "a1", "a2", "a3",
                                "Ad00", "Ad01", "Ad02", "Ad10", "Ad11", "Ad12", "Ad20", "Ad21", "Ad22",
                                "Bd0", "Bd1", "Bd2", "L0", "L1", "L2", "area", "spring", "x_s",
                                # the Kalman observer's roll-off on its velocity (Butterworth b, a)
                                # and the one on a_hat's input
                                "ob0", "ob1", "ob2", "ob3", "oa0", "oa1", "oa2", "oa3",
                                "ab0", "ab1", "ab2", "ab3", "aa0", "aa1", "aa2", "aa3"))
_POLE, _GAIN, _B0 = OP.pole, OP.gain, OP.b0
N_OBS_PARAMS = len(OP)
#: the observer's option flags (int64, hydrocli.model.layout.pack_flags): the 3-tap median, the
#: true velocity, the pressure Butterworth, the Kalman observer and its options (force input from
#: the filtered pressure, the roll-off on its velocity, a_hat from its own roll-off)
OF = layout("ObserverFlags", ("median", "velocity_true", "pressure_filter", "kalman",
                              "kal_filtered_input", "kal_out", "kal_acc"))
# observer state layout
_S_LPD = 0          # 2
_S_ACC = 2          # 2
_S_MED = 4          # 1 + 9
_S_IIR = 14         # 6
_S_KAL = 20         # 3: the Kalman prediction s^-
_S_OUT = 23         # 6: the Kalman output low-pass (direct form I, order <= 3)
_S_ACF = 29         # 6: the low-pass on a_hat's input (order 1)
N_OBS_STATE = 35
N_Z = 5


@njit(cache=True)
def observe_init(op, of, st, y):
    """Bumpless start of every filter from the first measurement y = [x1, PL, xv, v_true]."""
    lpd_init(st[_S_LPD:_S_LPD + 2], y[0])
    # a_hat differentiates x2_hat, which starts at 0 (LPD) or at the true velocity
    lpd_init(st[_S_ACC:_S_ACC + 2], y[3] if of[OF.velocity_true] else 0.0)
    median_init(st[_S_MED:_S_MED + 1 + MEDIAN_LEN], 0.0)
    iir_init(st[_S_IIR:_S_IIR + 6], y[1], op[_B0:_B0 + 4], op[_B0 + 4:_B0 + 8])
    kalman_init(st[_S_KAL:_S_KAL + 3], y[0], y[1], op[OP.area], op[OP.spring], op[OP.x_s])
    iir_init(st[_S_OUT:_S_OUT + 6], 0.0, op[OP.ob0:OP.ob3 + 1], op[OP.oa0:OP.oa3 + 1])
    iir_init(st[_S_ACF:_S_ACF + 6], 0.0, op[OP.ab0:OP.ab3 + 1], op[OP.aa0:OP.aa3 + 1])


@njit(cache=True)
def observe_step(op, of, st, y, z, log, k):
    """z = [x1, x2_hat, x3_hat, x4, a_hat] from y = [x1, PL, xv, v_true].

    x2_hat is the LPD of x1 (then the optional median), the Kalman observer's estimate, or
    the true velocity;
    x3_hat is PL through the optional Butterworth; a_hat is the LPD of x2_hat (of the
    observer's velocity through its acceleration roll-off when that is on).
    Writes (x2_hat, x3_hat, a_hat) to log[k, 0:3] when k is a row of the log.
    """
    x1 = y[0]
    v = lpd_step(st[_S_LPD:_S_LPD + 2], x1, op[_POLE], op[_GAIN])
    if of[OF.median]:
        v = median_step(st[_S_MED:_S_MED + 1 + MEDIAN_LEN], v)
    p = iir_step(st[_S_IIR:_S_IIR + 6], y[1], op[_B0:_B0 + 4], op[_B0 + 4:_B0 + 8])
    if not of[OF.pressure_filter]:
        p = y[1]
    va = 0.0
    if of[OF.kalman]:
        pin = p if of[OF.kal_filtered_input] else y[1]
        v, dh = kalman_step(st[_S_KAL:_S_KAL + 3], x1, pin, op[OP.Ad00:OP.Ad22 + 1], op[OP.Bd0:OP.Bd2 + 1],
                            op[OP.L0:OP.L2 + 1])
        if of[OF.kal_acc]:  # a_hat from its own, lower roll-off of the observer's velocity
            va = iir_step(st[_S_ACF:_S_ACF + 6], v, op[OP.ab0:OP.ab3 + 1], op[OP.aa0:OP.aa3 + 1])
        if of[OF.kal_out]:
            v = iir_step(st[_S_OUT:_S_OUT + 6], v, op[OP.ob0:OP.ob3 + 1], op[OP.oa0:OP.oa3 + 1])
    if of[OF.velocity_true]:
        v = y[3]
    z[0] = x1
    z[1] = v
    z[2] = p
    z[3] = y[2]
    z[4] = lpd_step(st[_S_ACC:_S_ACC + 2], va if of[OF.kal_acc] else v, op[_POLE], op[_GAIN])
    if 0 <= k < log.shape[0]:
        log[k, 0] = v
        log[k, 1] = p
        log[k, 2] = z[4]


@dataclass(frozen=True)
class ObserverConfig:
    """How the controller sees the plant (config ``controller.velocity`` / ``controller.pressure_filter``)."""

    velocity: str = "lpd"          # "lpd", "observer" or "true"
    cutoff: float = 70.0           # rad/s, LPD corner
    median: bool = True
    pressure_filter: bool = False  # 3rd-order Butterworth on PL
    pressure_cutoff: float = 10.0  # Hz
    #: the model the Kalman observer is designed from: m kg, k N/m, A m^2, x_s m
    model: tuple[float, float, float, float] = (24.0, 16010.0, 3.2673e-4, 0.0)
    position_noise: float = 2.0e-5  # m
    force_walk: float = 1.0e3       # N/s^0.5
    force_input: str = "measured"   # "measured" PL or "filtered" (the controller's x3_hat)
    output_cutoff: float = 0.0      # rad/s: Butterworth low-pass on the observer's velocity (0: none)
    output_order: int = 1           # its order, 1..3
    #: rad/s: a_hat is the LPD of the observer's velocity through this 1st-order Butterworth
    #: instead of the LPD of x2_hat (0: of x2_hat)
    acceleration_cutoff: float = 0.0

    def kalman(self, T: float) -> KalmanDesign:
        m, k, A, _ = self.model
        return kalman_design(m, k, A, T, self.position_noise, self.force_walk)

    def flags(self) -> np.ndarray:
        """The option flags laid out by OF."""
        kal = self.velocity == "observer"
        return pack_flags(OF, dict(
            median=self.median and self.velocity == "lpd", velocity_true=self.velocity == "true",
            pressure_filter=self.pressure_filter, kalman=kal,
            kal_filtered_input=kal and self.force_input == "filtered" and self.pressure_filter,
            kal_out=kal and self.output_cutoff > 0.0, kal_acc=kal and self.acceleration_cutoff > 0.0))

    def pack(self, T: float) -> np.ndarray:
        """The parameter vector laid out by OP (the flags: ``flags``)."""
        op = np.zeros(N_OBS_PARAMS)
        op[_POLE], op[_GAIN] = lpd_coefficients(self.cutoff, T)
        if self.pressure_filter:
            b, a = butter_coefficients(3, self.pressure_cutoff, 1.0 / T)
        else:  # unused (the filter runs but its output is not read): a pass-through
            b, a = np.array([1.0, 0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0, 0.0])
        op[_B0:_B0 + 4] = b
        op[_B0 + 4:_B0 + 8] = a
        m, k, A, x_s = self.model
        op[OP.area], op[OP.spring], op[OP.x_s] = A, k, x_s
        ob, oa = np.zeros(4), np.zeros(4)
        ob[0] = oa[0] = 1.0  # the observer's output filters: pass-throughs unless a roll-off is asked for
        op[OP.ob0:OP.ob3 + 1], op[OP.oa0:OP.oa3 + 1] = ob, oa
        op[OP.ab0:OP.ab3 + 1], op[OP.aa0:OP.aa3 + 1] = ob, oa
        if self.velocity == "observer":
            kd = self.kalman(T)
            op[OP.Ad00:OP.Ad22 + 1] = kd.Ad.ravel()
            op[OP.Bd0:OP.Bd2 + 1] = kd.Bd
            op[OP.L0:OP.L2 + 1] = kd.L
            if self.output_cutoff > 0.0:
                b, a = butter_coefficients(self.output_order, self.output_cutoff / (2.0 * math.pi), 1.0 / T)
                ob[:b.size], oa[:a.size] = b, a
            op[OP.ob0:OP.ob3 + 1], op[OP.oa0:OP.oa3 + 1] = ob, oa
            if self.acceleration_cutoff > 0.0:
                b, a = butter_coefficients(1, self.acceleration_cutoff / (2.0 * math.pi), 1.0 / T)
                op[OP.ab0:OP.ab0 + 2], op[OP.aa0:OP.aa0 + 2] = b, a
        return op


class Observer:
    """The estimator chain with its state arrays (a thin holder around the kernels): parameters
    laid out by ``OP``, option flags by ``OF``."""

    params_layout, flags_layout = OP, OF

    signals = (
        ("velocity_estimate", "m/s", "x2_hat: velocity seen by the controller (LPD+median, observer or true)"),
        ("pressure_estimate", "Pa", "x3_hat: load pressure seen by the controller"),
        ("acceleration_estimate", "m/s^2", "a_hat: LPD of x2_hat (observer: of its a_hat roll-off)"),
    )

    def __init__(self, cfg: ObserverConfig, T: float):
        self.cfg = cfg
        self.params = cfg.pack(T)
        self.flags = cfg.flags()
        self.state = np.zeros(N_OBS_STATE)
        self.z = np.zeros(N_Z)

    def init(self, y: np.ndarray) -> None:
        observe_init(self.params, self.flags, self.state, y)

    def step(self, y: np.ndarray, log: np.ndarray, k: int) -> np.ndarray:
        """z from y; the three estimates go to log[k, 0:3]."""
        observe_step(self.params, self.flags, self.state, y, self.z, log, k)
        return self.z


# ---------------------------------------------------------------- array helpers


def lpd_filter(x: np.ndarray, cutoff: float, T: float, state: np.ndarray | None = None):
    """Run the LPD over an array; returns (y, state) so chunks chain exactly."""
    pole, gain = lpd_coefficients(cutoff, T)
    x = np.asarray(x, dtype=np.float64)
    if state is None:
        state = np.zeros(2)
        lpd_init(state, x[0])
    y = np.empty_like(x)
    for i in range(x.size):
        y[i] = lpd_step(state, x[i], pole, gain)
    return y, state


def median_filter(s: np.ndarray, state: np.ndarray | None = None):
    """Run the 3-tap (k, k-4, k-8) median over an array; returns (y, state)."""
    s = np.asarray(s, dtype=np.float64)
    if state is None:
        state = np.zeros(1 + MEDIAN_LEN)
        median_init(state, s[0])
    y = np.empty_like(s)
    for i in range(s.size):
        y[i] = median_step(state, s[i])
    return y, state


def iir_filter(x: np.ndarray, b: np.ndarray, a: np.ndarray, state: np.ndarray | None = None):
    """Run the direct-form-I IIR over an array; returns (y, state)."""
    x = np.asarray(x, dtype=np.float64)
    n = b.shape[0] - 1
    if state is None:
        state = np.zeros(2 * n)
        iir_init(state, x[0], b, a)
    y = np.empty_like(x)
    for i in range(x.size):
        y[i] = iir_step(state, x[i], b, a)
    return y, state
