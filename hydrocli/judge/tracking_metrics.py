"""Metrics of the tracking controllers (thesis chapters 3-6), listed in hydrocli.judge.metrics.EXTRA.

On t >= settle_time:

* ``phase_lag``: lag of the tracked signal behind its desired signal at the reference
  frequency, from least-squares fitted sinusoids a*sin + b*cos + c [deg]; ``gain_ratio``
  the ratio of the fitted amplitudes (sine references only);
* ``valve_rms_error``: RMS of x4d - x4 [m];
* ``gamma_hat_final``, ``gamma_hat_ratio`` (to the plant's true gamma = Cv/Ch, sim) and
  ``gamma_hat_p2p_pct``: its peak-to-peak over the last two reference periods in % of
  its mean (the thesis: within 0.8 %); per direction too when directional, where
  ``gamma_hat_p2p_pct`` is the larger of the two estimates' own ripples and
  ``gamma_hat_direction_gap_pct`` the gap between their final values in % of their mean (the
  active estimate jumps by it at each valve reversal);
* force tracking: ``force_rms_error``, ``force_max_error`` and both in % of the amplitude
  against F = A*PL - Ff (sim only; the primary ``rms_error`` is against F_est), and
  ``overshoot_pct``: how far the tracked signal's peak passes the reference's, in % of the
  amplitude (the thesis's 33 % at 2 Hz on the rig);
* force tracking, the load force (MODEL.md §5): ``load_force_rms_error``,
  ``load_force_max_error`` and both in % of the amplitude against
  F_load = F_spring(x1) = k*(x1 - x_s) (``load_force``: in sim from the true position, on a
  rig from a logged load-cell channel ``load_force``; absent on a run with neither, never
  made up from the measured position);
* ``valve_rms_error_pct``: RMS of x4d - x4 in % of the RMS of x4d about its mean;
* ``observer_gain_*`` (``observer_gains``): the steady-state Kalman gains of the velocity
  observer, when the controller uses it, and ``observer_output_cutoff`` /
  ``observer_acceleration_cutoff`` (rad/s, 0: none), the roll-offs its velocity and a_hat's
  input go through.
The verdict lives in hydrocli.judge.verdict.
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
import mmap
import threading

import numpy as np

from hydrocli.judge import fit_kernels
from hydrocli.model.signals import prefer
from hydrocli.model.controllers import REGISTRY


#: least-squares fits kept per process (a sweep's points and the fits of one run share their
#: time axis): at most this many, of at most ``_DESIGN_MAX_ROWS`` rows each (22 columns: 5.8 MB)
_DESIGN_KEEP = 4
#: harmonics of the reference frequency in the harmonic design (``harmonic_design``): the
#: verdict fits them out of the tracking error (hydrocli.judge.verdict)
HARMONICS = 10
_DESIGN_MAX_ROWS = 32768
#: a window of more rows makes its harmonics by angle addition (``harmonic_design``); the streamed
#: designs (longer than ``_DESIGN_MAX_ROWS``) are all such windows
ROTATE_ROWS = _DESIGN_MAX_ROWS
_DESIGNS: dict = {}
#: Gram matrices of streamed designs (longer than ``_DESIGN_MAX_ROWS``) kept per process, with
#: their time axis: at most this many
_LONG_KEEP = 2
_LONG_GRAMS: dict = {}
#: the rows of a streamed design, made in its first pass, are kept for its residual pass in a
#: buffer of this thread's, reused by every later long fit (``_rows_buffer``): up to this many
#: values, 2^18 rows of 24 columns, 50 MB (a longer design keeps each row's sine and cosine
#: alone, two values a row, or makes its rows again)
_SCRATCH_MAX = (1 << 18) * 24
_SCRATCH = threading.local()
_NONE = np.empty(0)
#: the designs kept within ``designs_shared`` (None outside it)
_SCOPE: contextvars.ContextVar = contextvars.ContextVar("hydroservo_designs", default=None)


class Fit:
    """A linear least-squares fit y ~ M c over a fixed design M (n x p, p small), solved by the
    normal equations with numpy's elementwise reductions only, never BLAS: a multi-threaded
    BLAS splits its sums by the number of threads it has at the moment (OpenBLAS runs a
    concurrent caller single-threaded), so ``np.linalg.lstsq`` gave results that differed in
    their last bits between a pool worker, a Dask thread and a notebook, and the same config
    and seed must give the same metrics everywhere.  The design's sin/cos bases over many
    periods are close to orthogonal, so the normal equations lose nothing that matters."""

    def __init__(self, M: np.ndarray, G: np.ndarray | None = None):
        self.M = M
        self._compiled = _compiled(M) and M.ndim == 2 and 2 <= M.shape[1] <= fit_kernels.PAIRWISE_BLOCK
        #: the Gram matrix M^T M (``gram``), given when known
        self.G = gram(M) if G is None else G
        self.G_inv = np.ascontiguousarray(_invert(self.G))
        self._columns: dict = {}
        #: M transposed (p x n, C order) for the residuals, made with the first of them
        self._MT: np.ndarray | None = None

    def columns(self, idx: tuple[int, ...]) -> Fit:
        """The fit over the columns ``idx`` of M, in that order (made once): its Gram matrix is
        the block of this one's (each entry the same products summed in the same order), so it
        is the fit a design of those columns alone gives, bit for bit."""
        sub = self._columns.get(idx)
        if sub is None:
            M = np.ascontiguousarray(self.M[:, list(idx)])
            M.flags.writeable = False
            sub = self._columns[idx] = Fit(M, np.ascontiguousarray(self.G[np.ix_(idx, idx)]))
        return sub

    def coefficients(self, y: np.ndarray) -> np.ndarray:
        # rhs_j = sum_i M_ij y_i, summed in i order (no BLAS, no n x p temporary): the compiled
        # kernel, or einsum's own loop, which sums in that order too, as (M * y[:, None]).sum(axis=0)
        # does (the same bits on every shipped preset, tests/test_design_cache.py).  A numpy
        # whose einsum fuses the multiply-add (an aarch64 build) rounds otherwise: the test fails
        # there, and its bits are that machine's, as np.sin's already are
        if self._compiled and _compiled(y) and y.ndim == 1:
            return fit_kernels.fit_rows(self.M, self.G_inv, np.ascontiguousarray(y)[None, :], False)[0][0]
        rhs = np.einsum("ij,i->j", self.M, y)
        return (self.G_inv * rhs[None, :]).sum(axis=1)

    def coefficients_of(self, Y: list[np.ndarray]) -> list[np.ndarray]:
        """``coefficients`` of each series of Y (bit for bit), every right-hand side in one pass."""
        if self._compiled and Y and all(_compiled(y) and y.ndim == 1 for y in Y):
            return list(fit_kernels.fit_rows(self.M, self.G_inv, np.stack(Y), False)[0])
        return [self.coefficients(y) for y in Y]

    def predict(self, c: np.ndarray) -> np.ndarray:
        """M c, each row summed as ``(M * c[None, :]).sum(axis=1)`` sums it."""
        return (self.M * c[None, :]).sum(axis=1)

    def residuals(self, Y: list[np.ndarray]) -> list[np.ndarray]:
        """y - M c(y) of each series y of Y (``predict(coefficients(y))``, bit for bit), every
        series' right-hand side in one pass over M and every residual in one more, over the
        transposed design (``fit_kernels.residuals_t``, made once per fit: a sweep's points share
        it with their design)."""
        if self._compiled and all(_compiled(y) and y.ndim == 1 for y in Y) and Y:
            Ys = np.stack(Y)
            C, _ = fit_kernels.fit_rows(self.M, self.G_inv, Ys, False)
            if self._MT is None:
                MT = np.ascontiguousarray(self.M.T)
                MT.flags.writeable = False
                self._MT = MT
            return list(fit_kernels.residuals_t(self._MT, C, Ys))
        return [y - self.predict(self.coefficients(y)) for y in Y]


class StreamedFit:
    """The ``Fit`` over the harmonic design [1, t - mean(t), s_h, c_h for h = 1 .. harmonics] of
    the angular frequency ``w`` at the columns ``cols`` (``harmonic_design``'s, bit for bit),
    without a design array of its own: the compiled kernels make each block of four rows in a
    small buffer as they sum the Gram matrix and the right-hand sides
    (``fit_kernels.streamed_gram_rhs``), and the residuals (``streamed_fit``) make each row again
    from the sines and cosines that pass left in this thread's reused buffer (``_rows_buffer``),
    or from new ones.  A long window's design is tens of MB that numpy would allocate per run,
    in huge pages whose first touch stalls; even the whole rows kept in a buffer cost a first
    run more in fresh pages (34 MB for 200 s) than making them again from sin and cos costs.  The Gram matrix is
    summed in the first pass that needs it, with that pass's right-hand sides."""

    def __init__(self, t: np.ndarray, mean: float, w: float, harmonics: int, cols: tuple[int, ...],
                 G: np.ndarray | None = None):
        self.t, self.mean, self.w, self.harmonics = t, mean, float(w), int(harmonics)
        self.cols = np.array(cols, dtype=np.int64)
        self.G = G
        self.G_inv = None if G is None else np.ascontiguousarray(_invert(G))
        self._columns: dict = {}
        #: called with the Gram matrix once summed (``design`` keeps it for the time axis)
        self.on_gram = None

    def _rhs(self, Y: np.ndarray, M: np.ndarray = _NONE) -> np.ndarray:
        G, r = fit_kernels.streamed_gram_rhs(self.t, self.mean, self.w, self.harmonics, self.cols, Y,
                                             self.G is None, M)
        if self.G is None:
            self.G = G
            self.G_inv = np.ascontiguousarray(_invert(G))
            if self.on_gram is not None:
                self.on_gram(G)
        return r

    def columns(self, idx: tuple[int, ...]) -> StreamedFit:
        """The fit over the columns ``idx`` of this design: its Gram matrix the block of this
        one's when known, else summed over those columns alone (the same products in the same
        order: the same bits), with the harmonics made only up to the highest they use (each
        harmonic's values do not depend on how many are made)."""
        sub = self._columns.get(idx)
        if sub is None:
            cols = tuple(int(self.cols[i]) for i in idx)
            top = max([(c - 2) // 2 + 1 for c in cols if c >= 2], default=0)
            G = None if self.G is None else np.ascontiguousarray(self.G[np.ix_(idx, idx)])
            sub = self._columns[idx] = StreamedFit(self.t, self.mean, self.w, top, cols, G)
        return sub

    def _fit(self, Y: list[np.ndarray], residuals: bool) -> tuple[np.ndarray, np.ndarray]:
        Ys = _buffer("series", len(Y) * self.t.size).reshape(len(Y), self.t.size)
        for s, y in enumerate(Y):
            Ys[s] = y
        M = _rows_buffer(self.t.size, self.cols.size, self.harmonics) if residuals else _NONE
        r = self._rhs(Ys, M)  # (the Gram matrix too, in this pass, when not yet known)
        return fit_kernels.streamed_fit(self.t, self.mean, self.w, self.harmonics, self.cols, self.G_inv, r, Ys,
                                        residuals, M)

    def coefficients(self, y: np.ndarray) -> np.ndarray:
        return self._fit([y], False)[0][0]

    def coefficients_of(self, Y: list[np.ndarray]) -> list[np.ndarray]:
        """``coefficients`` of each series of Y, every right-hand side in one pass."""
        return list(self._fit(Y, False)[0]) if Y else []

    def residuals(self, Y: list[np.ndarray]) -> list[np.ndarray]:
        """y - M c(y) of each series y of Y (``Fit.residuals``, bit for bit): one pass for the
        right-hand sides (and the Gram matrix), one for the residuals."""
        return list(self._fit(Y, True)[1]) if Y else []


def _rows_buffer(n: int, p: int, harmonics: int) -> np.ndarray:
    """The buffer a streamed design of n rows and p columns leaves its rows in for its residual
    pass (``fit_kernels._kept``), this thread's (``_buffer``): room for the whole rows once the
    thread has had a long fit (a sweep's long points, a session's runs: its pages are reused
    from then on), else for each row's sine and cosine alone, two values a row (a process's one
    long run, whose fresh pages, 34 MB for 200 s, would cost it more than making the rest of
    each row again costs: 25 ms against 9); none beyond ``_SCRATCH_MAX``."""
    bufs = getattr(_SCRATCH, "bufs", None) or {}
    had = bufs.get("rows")
    whole = n * p
    if whole <= _SCRATCH_MAX and ((had is not None and had.size >= whole) or getattr(_SCRATCH, "long_fit", False)):
        return _buffer("rows", whole)
    _SCRATCH.long_fit = True
    if harmonics and 2 * n <= _SCRATCH_MAX:
        return _buffer("rows", 2 * n)
    return _NONE


def _buffer(name: str, size: int) -> np.ndarray:
    """The first ``size`` values of this thread's buffer ``name``, grown as needed and reused by
    every later long fit of the thread.  Its pages are ordinary ones, from a private anonymous
    mapping of its own (a shared one, ``mmap``'s default, faults its pages in slower): numpy
    asks the kernel to back an array of several MB with huge pages, whose first touch stalls
    for tens of ms on a fragmented machine (its defragmentation).  The caller writes every
    value it reads."""
    bufs = getattr(_SCRATCH, "bufs", None)
    if bufs is None:
        bufs = _SCRATCH.bufs = {}
    buf = bufs.get(name)
    if buf is None or buf.size < size:
        buf = bufs[name] = np.frombuffer(mmap.mmap(-1, max(8, 8 * size), flags=mmap.MAP_PRIVATE), dtype=np.float64)
    return buf[:size]


def _compiled(a: np.ndarray) -> bool:
    """The compiled kernels take ``a``: float64 (they round as numpy rounds float64).  A design
    of one column is numpy's (an n x 1 array reduces as a contiguous series, pairwise)."""
    return isinstance(a, np.ndarray) and a.dtype == np.float64 and a.ndim in (1, 2)


def gram(M: np.ndarray) -> np.ndarray:
    """The Gram matrix M^T M, G_ij = sum_k M_kj M_ki summed in row order: the compiled kernel,
    or column by column in numpy (elementwise product and sum), with the same bits."""
    if _compiled(M) and M.ndim == 2 and M.shape[1] >= 2:
        return fit_kernels.gram(M)
    p = M.shape[1]
    G = np.empty((p, p))
    for i in range(p):
        G[i] = (M * M[:, i:i + 1]).sum(axis=0)
    return G


def _invert(G: np.ndarray) -> np.ndarray:
    """G^-1 by Gauss-Jordan elimination with partial pivoting (p x p, p <= a few dozen), in
    elementwise numpy: the same bits on every thread count; a singular G gives its
    pseudo-inverse (a design with a column of zeros, e.g. t - mean(t) of one sample)."""
    p = G.shape[0]
    scale = float(np.abs(G).max()) if G.size else 0.0
    if scale == 0.0 or not np.isfinite(scale):
        return np.zeros_like(G)
    A = np.concatenate([G, np.eye(p)], axis=1)
    for j in range(p):
        r = j + int(np.argmax(np.abs(A[j:, j])))
        if abs(A[r, j]) <= 1e-13 * scale:  # a dependent column: leave it out of the fit
            A[:, j] = 0.0
            A[j, :] = 0.0
            continue
        if r != j:
            A[[j, r]] = A[[r, j]]
        A[j] = A[j] / A[j, j]
        col = A[:, j].copy()
        col[j] = 0.0
        A -= col[:, None] * A[j][None, :]
    return A[:, p:]


@contextlib.contextmanager
def designs_shared():
    """Within the block every design made is kept, whatever its size, until the block ends:
    the fits of one run's metrics and verdict share theirs (the verdict fits one design to
    each of up to five signals; over a long run's window that design, 22 columns of up to
    2^18 rows, is a ``StreamedFit`` whose Gram matrix is summed once for them all).  Per thread and task
    (``contextvars``), so concurrent judges in threads keep their own."""
    token = _SCOPE.set({})
    try:
        yield
    finally:
        _SCOPE.reset(token)


def design(key: tuple, t: np.ndarray, build, stream=None) -> Fit | StreamedFit:
    """The fit over the design matrix ``build()`` of the time axis ``t``, made once per (key, t):
    the sin/cos bases of a fit and their normal equations cost more than the fit itself (22
    transcendental columns of 10 000 rows).  A cached fit holds the very array ``build()``
    gave for an equal ``t`` (same values, bit for bit), read-only.  Designs of more than
    ``_DESIGN_MAX_ROWS`` rows are kept only within ``designs_shared``, and are streamed
    (``stream()``, a ``StreamedFit``: never made) where ``stream`` is given and returns one."""
    k = (key, t.size, float(t[0]), float(t[-1])) if t.size else (key, 0)
    if t.size > _DESIGN_MAX_ROWS:
        scope = _SCOPE.get()
        hit = scope.get(k) if scope is not None else None
        if hit is not None and (hit[0] is t or np.array_equal(hit[0], t)):
            return hit[1]
        fit = _streamed(k, t, stream) if stream is not None else None
        fit = fit or _fit(build())
        if scope is not None:
            scope[k] = (t, fit)
        return fit
    hit = _DESIGNS.get(k)
    if hit is not None and np.array_equal(hit[0], t):
        return hit[1]
    fit = _fit(build())
    _keep(_DESIGNS, _DESIGN_KEEP, k, t, fit)
    return fit


def _keep(cache: dict, most: int, k: tuple, t: np.ndarray, value) -> None:
    """``cache[k] = (a copy of t, value)``, the oldest entries dropped to keep at most ``most``."""
    try:
        while len(cache) >= most:
            cache.pop(next(iter(cache)), None)
    except (RuntimeError, StopIteration):  # (another thread changed it meanwhile: no matter)
        pass
    cache[k] = (np.array(t, copy=True), value)


def _streamed(k: tuple, t: np.ndarray, stream) -> StreamedFit | None:
    """``stream()``, with the Gram matrix of an equal time axis when one was summed before in
    this process (it depends on the time axis alone: a sweep's long points, repeated runs),
    else keeping the one it sums (``_LONG_KEEP`` at most, with a copy of their time axis)."""
    fit = stream()
    if fit is None:
        return None
    hit = _LONG_GRAMS.get(k)
    if hit is not None and np.array_equal(hit[0], t):
        return type(fit)(fit.t, fit.mean, fit.w, fit.harmonics, tuple(fit.cols), hit[1])

    fit.on_gram = lambda G: _keep(_LONG_GRAMS, _LONG_KEEP, k, t, G)
    return fit


def _fit(M: np.ndarray) -> Fit:
    M.flags.writeable = False  # (a design is never written once made; one compiled signature)
    return Fit(M)


def harmonic_design(t: np.ndarray, w: float, harmonics: int) -> np.ndarray:
    """The n x (2 + 2 harmonics) design [1, t - mean(t), s_h, c_h for h = 1 .. harmonics],
    C-ordered, s_h and c_h the sine and cosine of h w t, both from the compiled kernel where
    its libm agrees with numpy's (``_trig_agrees``), else from numpy, the same bits:

    * up to ``ROTATE_ROWS`` rows, ``np.sin(h * w * t)`` and ``np.cos(h * w * t)``;
    * a longer window's: s_1 = np.sin(w * t), c_1 = np.cos(w * t), then by
      angle addition s_h = s_(h-1) c_1 + c_(h-1) s_1, c_h = c_(h-1) c_1 - s_(h-1) s_1, as close
      to sin(h w t) as np.sin(h * w * t) is (whose argument's rounding is a few eps times
      h w t), for one sine and one cosine a row instead of one per harmonic (most of what a
      long window's fit cost).  A short window keeps np.sin's values: over a fraction of a
      period (a run shorter than its settle time) the normal equations are so ill-conditioned
      that their last bits decide the verdict."""
    M = np.empty((t.size, 2 + 2 * harmonics))
    M[:, 0] = 1.0
    M[:, 1] = t - t.mean()
    _trig_columns(t, float(w), int(harmonics), t.size > ROTATE_ROWS, M, 2)
    return M


def streamed_design(t: np.ndarray, w: float, harmonics: int) -> StreamedFit | None:
    """The ``StreamedFit`` of ``harmonic_design(t, w, harmonics)`` (the same values, never made)
    of a long window (more than ``ROTATE_ROWS`` rows), or None where the compiled kernels
    cannot give numpy's bits (not float64, or the C library's sin and cos differ from
    numpy's, ``_trig_agrees``) and for a shorter window."""
    if not (isinstance(t, np.ndarray) and t.dtype == np.float64 and t.ndim == 1 and t.size > ROTATE_ROWS
            and (harmonics == 0 or _trig_agrees(streamed=True))):
        return None
    return StreamedFit(np.ascontiguousarray(t), float(t.mean()), float(w), int(harmonics),
                       tuple(range(2 + 2 * harmonics)))


def _trig_columns(t: np.ndarray, w: float, harmonics: int, rotate: bool, M: np.ndarray, first: int) -> None:
    """M[:, first + 2(h-1)] = s_h, M[:, first + 2(h-1) + 1] = c_h for h = 1 .. harmonics
    (``harmonic_design``; ``rotate``: by angle addition): the compiled kernel, or numpy's
    expressions of the same steps."""
    if not harmonics:
        return
    if t.dtype == np.float64 and _trig_agrees():
        fit_kernels.harmonic_columns(t, w, harmonics, rotate, M, first)
        return
    if not rotate:
        for h in range(1, harmonics + 1):
            M[:, first + 2 * h - 2] = np.sin(h * w * t)
            M[:, first + 2 * h - 1] = np.cos(h * w * t)
        return
    s1, c1 = np.sin(w * t), np.cos(w * t)
    s, c = s1, c1
    for h in range(harmonics):
        if h:
            s, c = s * c1 + c * s1, c * c1 - s * s1
        M[:, first + 2 * h] = s
        M[:, first + 2 * h + 1] = c


@functools.lru_cache(maxsize=2)
def _trig_agrees(streamed: bool = False) -> bool:
    """A compiled kernel's sin and cos (the C library's) give numpy's bits on a probe of
    arguments from 1e-9 to 1e9 of either sign (where numpy has its own vectorised sin and
    cos, they may differ: the columns are then numpy's).  The kernel probed is the one the
    design will use: ``harmonic_columns``, or (``streamed``) ``streamed_gram_rhs``, whose sines
    and cosines it leaves in its buffer, so a long run's first fit loads no kernel for the probe alone."""
    x = np.geomspace(1e-9, 1e9, 1201)
    x = np.concatenate([x, -x, np.arange(1024) * 7.3e-3, [0.0, -0.0]])
    if streamed:  # (sin(1 * x), cos(1 * x) of each row, as a design with harmonics leaves them)
        rows = np.empty(2 * x.size)
        fit_kernels.streamed_gram_rhs(x, 0.0, 1.0, 1, np.array([2, 3], dtype=np.int64), np.empty((0, x.size)),
                                      False, rows)
        M = rows.reshape(x.size, 2)
    else:
        M = np.empty((x.size, 2))
        fit_kernels.harmonic_columns(x, 1.0, 1, False, M, 0)
    return np.array_equal(M[:, 0], np.sin(x)) and np.array_equal(M[:, 1], np.cos(x))


def harmonic_fit(t: np.ndarray, f: float, harmonics: int = HARMONICS) -> Fit:
    """The fit over ``harmonic_design(t, 2 pi f, harmonics)`` (``design``: made once per time
    axis and frequency; the verdict's residuals and the sinusoid fits share it)."""
    w = 2.0 * np.pi * f
    return design(("harmonics", float(f), harmonics), t, lambda: harmonic_design(t, w, harmonics),
                  lambda: streamed_design(t, w, harmonics))


def fit_sinusoid(t: np.ndarray, y: np.ndarray, f: float) -> tuple[float, float, float]:
    """(amplitude, phase rad, offset) of the least-squares fit y ~ A sin(2 pi f t + phase) + c:
    over the columns [sin(w t), cos(w t), 1] of the harmonic design (``harmonic_fit``)."""
    return fit_sinusoids(t, [y], f)[0]


def fit_sinusoids(t: np.ndarray, Y: list[np.ndarray], f: float) -> list[tuple[float, float, float]]:
    """``fit_sinusoid`` of each series of Y (bit for bit), in one pass over the rows."""
    fit = harmonic_fit(t, f).columns((2, 3, 0))
    out = []
    for a, b, c in fit.coefficients_of(Y):
        out.append((float(np.hypot(a, b)), float(np.arctan2(b, a)), float(c)))
    return out


def load_force(signals: dict, cfg) -> np.ndarray | None:
    """F_load [N] of MODEL.md §5: the force a load cell between the rod and the spring reads,
    F_spring(x1) = k*(x1 - x_s), k*max(x1 - x_s, 0) with ``spring: contact`` (the reduced model
    of eq. 2.3: k*x1).  A logged ``load_force`` channel where the run has one (a rig's load
    cell), else from the true position ``position_true`` (sim); None otherwise: a rig run
    without a load cell has no load force."""
    if "load_force" in signals:
        return signals["load_force"]
    x = signals.get("position_true")
    if x is None:
        return None
    P = cfg.plant.parameters()
    if cfg.plant.model == "reduced":
        return P.k * x
    d = x - P.x_s
    if cfg.plant.spring == "contact":
        d = np.maximum(d, 0.0)
    return P.k * d


def tracked_pair(signals: dict, quantity: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(desired, actual) of the tracked quantity: x3d vs PL for pressure, F_ref vs F_est (else F) for force."""
    if quantity == "pressure":
        desired = signals.get("pressure_desired", signals.get("reference"))
        return desired, signals["load_pressure"]
    if quantity == "force":
        f = prefer(signals, "force_estimate", "force")
        return (signals["reference"], f) if f is not None else None
    if quantity == "position":
        return signals["reference"], signals["position"]
    return None


def tracking(signals: dict, mask: np.ndarray, cfg) -> dict[str, tuple[float, str]]:
    out: dict[str, tuple[float, str]] = {}
    t = signals["t"][mask]
    q = cfg.reference.quantity
    pair = tracked_pair(signals, q)
    if pair is not None and cfg.reference.kind == "sine" and t.size > 10:
        des, act = pair[0][mask], pair[1][mask]
        if np.all(np.isfinite(des)) and np.all(np.isfinite(act)):
            f = cfg.reference.frequency
            (a_d, p_d, _), (a_a, p_a, _) = fit_sinusoids(t, [des, act], f)
            lag = np.degrees(p_d - p_a)
            out["phase_lag"] = (float((lag + 180.0) % 360.0 - 180.0), "deg")
            out["gain_ratio"] = (a_a / a_d if a_d > 0 else float("nan"), "1")
    if pair is not None and t.size:
        des, act = pair[0][mask], pair[1][mask]
        amp = abs(cfg.reference.amplitude)
        if amp > 0 and np.all(np.isfinite(act)):
            out["overshoot_pct"] = (float(100.0 * (act.max() - des.max()) / amp), "%")
    if q == "force" and "force" in signals and t.size:
        e = (signals["reference"] - signals["force"])[mask]
        rms, mx = float(np.sqrt(np.mean(e * e))), float(np.max(np.abs(e)))
        out["force_rms_error"] = (rms, "N")
        out["force_max_error"] = (mx, "N")
        amp = abs(cfg.reference.amplitude)
        if amp > 0:
            out["force_rms_error_pct"] = (100.0 * rms / amp, "%")
            out["force_max_error_pct"] = (100.0 * mx / amp, "%")
    fl = load_force(signals, cfg) if q == "force" and t.size else None
    if fl is not None:
        e = (signals["reference"] - fl)[mask]
        rms, mx = float(np.sqrt(np.mean(e * e))), float(np.max(np.abs(e)))
        out["load_force_rms_error"] = (rms, "N")
        out["load_force_max_error"] = (mx, "N")
        amp = abs(cfg.reference.amplitude)
        if amp > 0:
            out["load_force_rms_error_pct"] = (100.0 * rms / amp, "%")
            out["load_force_max_error_pct"] = (100.0 * mx / amp, "%")
    if "valve_desired" in signals:
        xd = signals["valve_desired"][mask]
        e = (xd - signals["valve_position"][mask])
        ok = np.isfinite(e)
        if ok.any():
            rms = float(np.sqrt(np.mean(e[ok] ** 2)))
            out["valve_rms_error"] = (rms, "m")
            spread = float(np.std(xd[ok]))
            if spread > 0:
                out["valve_rms_error_pct"] = (100.0 * rms / spread, "%")
    P = cfg.plant.parameters()
    if "gamma_hat" in signals and cfg.controller.type == "adaptive_backstepping":
        period = 1.0 / cfg.reference.frequency if cfg.reference.kind in ("sine", "square") else 1.0
        tt = signals["t"]
        last = tt >= tt[-1] - 2.0 * period
        finals = {}
        for name in ("gamma_hat", "gamma_hat_upper", "gamma_hat_lower"):
            if name in signals:
                g = signals[name]
                g_end = g[last][np.isfinite(g[last])]
                if g_end.size:
                    suffix = name[len("gamma_hat"):]
                    finals[name] = float(g_end[-1])
                    out[f"gamma_hat{suffix}_final"] = (float(g_end[-1]), "Pa^0.5/(m s)")
                    out[f"gamma_hat{suffix}_ratio"] = (float(g_end[-1] / P.gamma), "1")
                    out[f"gamma_hat{suffix}_p2p_pct"] = (float(100.0 * np.ptp(g_end) / np.mean(g_end)), "%")
        if "gamma_hat_upper_p2p_pct" in out and "gamma_hat_lower_p2p_pct" in out:
            # directional: gamma_hat is the active estimate, so its own peak-to-peak is the gap
            # between the two estimates each time the valve reverses, not a ripple; the ripple is
            # each estimate's own, and the gap is reported by its name
            out["gamma_hat_p2p_pct"] = (max(out["gamma_hat_upper_p2p_pct"][0], out["gamma_hat_lower_p2p_pct"][0]), "%")
            up, lo = finals["gamma_hat_upper"], finals["gamma_hat_lower"]
            out["gamma_hat_direction_gap_pct"] = (float(200.0 * abs(up - lo) / (up + lo)) if up + lo else float("nan"),
                                                  "%")
    return out


def observer_gains(signals: dict, mask: np.ndarray, cfg) -> dict[str, tuple[float, str]]:
    """The velocity observer's steady-state Kalman gains L = [position, velocity, force] and the
    largest estimator pole magnitude, designed exactly as the controller designed them."""
    vel = getattr(cfg.controller, "velocity", None)
    if vel is None or vel.estimator != "observer":
        return {}

    ctl = REGISTRY[cfg.controller.type](cfg.controller, cfg.plant.parameters(), cfg.T, cfg.reference.quantity)
    kd = ctl.observer.cfg.kalman(cfg.T)
    out = {f"observer_gain_{n}": (float(g), u) for n, g, u in zip(("position", "velocity", "force"), kd.L,
                                                                 kd.UNITS)}
    out["observer_pole_max"] = (float(np.max(np.abs(kd.poles))), "1")
    out["observer_output_cutoff"] = (float(ctl.observer.cfg.output_cutoff), "rad/s")
    out["observer_acceleration_cutoff"] = (float(ctl.observer.cfg.acceleration_cutoff), "rad/s")
    return out
