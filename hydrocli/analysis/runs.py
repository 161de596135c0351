"""Stored runs as analysis reads them: lazily, one signal and one time window at a time.

``load_run(path, window=None)`` opens a run file and reads its attributes, its settings
(plant parameters, spring, settle time, from the stored resolved config) and the time base;
``run.read(name)`` reads one signal over the window (``t >= metrics.settle_time`` by
default, or an explicit ``(t0, t1)``), so a one-hour run never has to be in memory whole.
Read arrays are kept, least recently used dropped first beyond ``CACHE_BYTES`` (300 MB),
so a signal several figures draw is read once.

A run's ``kind`` is ``sim`` (hydroservo run) or ``measured`` (hydroservo import, a rig);
files written before the attribute existed count as ``sim``.  ``decimate`` is the min/max
decimation the figures draw with.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
import yaml

from hydrocli import storage
from hydrocli.model.params import PARAM_SETS, PlantParams


#: read signals are kept up to this many bytes per run (least recently used dropped first)
CACHE_BYTES = 300e6


class RunError(Exception):
    """A run that cannot be read or a bad request about it: one line for the user (exit code 2)."""


@dataclass
class Run:
    """A stored run: attributes, settings, and lazy access to its signals."""

    path: Path
    attrs: dict
    names: list[str]
    units: dict[str, str]
    origins: dict[str, str]
    params: PlantParams
    spring: str
    settle_time: float
    t_all: np.ndarray
    lo: int                  # window: samples lo .. hi-1
    hi: int
    window_note: str = ""
    #: the window was asked for (``plot --window``): a figure of a history (gamma_hat, phase) shows it
    #: too, instead of the whole record
    window_given: bool = False
    _cache: dict = field(default_factory=dict, repr=False)
    _uses: list = field(default_factory=list, repr=False)   # signals each coming step reads (``plan``)
    _step: int = 0

    # identity
    @property
    def run_id(self) -> str:
        return str(self.attrs.get("run_id", self.path.parent.name))

    @property
    def name(self) -> str:
        return str(self.attrs.get("name", self.path.parent.name))

    @property
    def status(self) -> str:
        return str(self.attrs.get("status", "?"))

    @property
    def kind(self) -> str:
        return str(self.attrs.get("kind", "sim"))

    @property
    def plant_model(self) -> str:
        return str(self.attrs.get("plant_model", ""))

    @property
    def controller(self) -> str:
        return str(self.attrs.get("controller", ""))

    @property
    def reference_quantity(self) -> str:
        return str(self.attrs.get("reference_quantity", ""))

    def config(self) -> dict:
        """The run's stored resolved config as a dict ({} if it has none or it cannot be read)."""
        try:
            doc = yaml.safe_load(str(self.attrs.get("config", "") or "")) or {}
        except yaml.YAMLError:
            return {}
        return doc if isinstance(doc, dict) else {}

    @property
    def verdict(self) -> str:
        v = str(self.attrs.get("verdict", ""))
        why = str(self.attrs.get("verdict_reason", ""))
        return f"{v}: {why}" if v and why else v

    @property
    def short_id(self) -> str:
        return self.run_id.split("_", 1)[0] if "_" in self.run_id else self.run_id

    @property
    def label(self) -> str:
        tag = "" if self.status == "complete" else f" [{self.status}]"
        kind = " [measured]" if self.kind == "measured" else ""
        return f"{self.name} ({self.short_id}){kind}{tag}"

    @property
    def rate(self) -> float:
        t = self.t_all
        return 1.0 / float(np.median(np.diff(t[: min(t.size, 1000)]))) if t.size > 1 else float("nan")

    def __contains__(self, name: str) -> bool:
        return name in self.names

    def has(self, *names: str) -> bool:
        return all(n in self.names for n in names)

    def read(self, name: str, whole_record: bool = False) -> np.ndarray:
        """Signal ``name`` over the window (or the whole record), float64.

        A window that holds most of the record (t >= settle_time, usually) is a view into the
        whole record, read once: a figure of the window and a history of the whole record
        (gamma_hat, phase) share one read."""
        if name not in self.names:
            raise RunError(f"signal {name!r}: not in run {self.run_id} (allowed: {', '.join(self.names)})")
        n = self.t_all.size
        if name == "t":   # held by the run already: never cached, never read again
            return self.t_all if whole_record else self.t_all[self.lo:self.hi]
        shared = 2 * (self.hi - self.lo) >= n
        key = (name, whole_record or shared)
        if key in self._cache:
            self._cache[key] = self._cache.pop(key)   # most recently used last
            data = self._cache[key]
        else:
            lo, hi = (0, n) if key[1] else (self.lo, self.hi)
            with storage.open_read(self.path) as f:
                data = np.asarray(f["signals"][name][lo:hi], dtype=np.float64)
            self._cache[key] = data
            self.forget(CACHE_BYTES)
        return data[self.lo:self.hi] if shared and not whole_record else data

    def head(self, name: str, n: int = 4096) -> np.ndarray:
        """The first ``n`` samples of the window (a cheap look, not cached)."""
        if name not in self.names:
            raise RunError(f"signal {name!r}: not in run {self.run_id} (allowed: {', '.join(self.names)})")
        with storage.open_read(self.path) as f:
            return np.asarray(f["signals"][name][self.lo:min(self.hi, self.lo + n)], dtype=np.float64)

    def plan(self, uses: list[set[str]]) -> None:
        """Tell the cache which signals each coming step (a figure) reads: beyond
        ``CACHE_BYTES`` the signal needed farthest ahead is dropped first (not the least
        recently used one), so a signal several figures draw is read once."""
        self._uses, self._step = [set(u) for u in uses], 0

    def at_step(self, i: int) -> None:
        self._step = i

    def _next_use(self, key) -> float:
        for j in range(self._step, len(self._uses)):
            if key[0] in self._uses[j]:
                return j
        return np.inf

    def forget(self, keep_bytes: float = 0.0) -> None:
        """Drop read signals until at most ``keep_bytes`` are kept: with a ``plan`` the one
        needed farthest ahead first, else the least recently used first."""
        total = sum(a.nbytes for a in self._cache.values())
        order = list(self._cache)
        if self._uses:
            order.sort(key=self._next_use, reverse=True)
        for k in order:
            if total <= keep_bytes:
                break
            total -= self._cache.pop(k).nbytes


def _yaml(text: str):
    return yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))


def _settings(attrs: dict, stored: dict[str, float] | None = None) -> tuple[PlantParams, str, float]:
    """(plant params, spring, settle_time) of a run.  The plant parameters are the ones the
    run stored (/plant_params, every field of PlantParams) when it has them; spring and
    settle time come from the stored resolved config.  A file without /plant_params is
    validated as a config (pydantic, imported only then), or, if that fails (e.g. a table
    reference whose CSV has moved), read from the YAML text directly."""
    text = str(attrs.get("config", ""))
    if stored is not None and set(PlantParams.names()) <= set(stored):
        try:
            raw = _yaml(text) or {}
            plant = raw.get("plant") or {}
            metrics = raw.get("metrics") or {}
            return (PlantParams(**{k: stored[k] for k in PlantParams.names()}), str(plant.get("spring", "linear")),
                    float(metrics.get("settle_time", 0.0)))
        except (yaml.YAMLError, AttributeError, TypeError, ValueError):
            pass
    from hydrocli.config import ConfigError, from_yaml_text

    try:
        cfg = from_yaml_text(text)
        return cfg.plant.parameters(), cfg.plant.spring, float(cfg.metrics.settle_time)
    except (ConfigError, yaml.YAMLError):
        pass
    try:
        raw = _yaml(text) or {}
        plant = raw.get("plant") or {}
        P = PARAM_SETS[plant.get("param_set", "thesis_rig")].replace(**(plant.get("params") or {}))
        return P, str(plant.get("spring", "linear")), float((raw.get("metrics") or {}).get("settle_time", 0.0))
    except (yaml.YAMLError, AttributeError, KeyError, TypeError, ValueError) as exc:
        raise RunError(f"the stored config cannot be read ({type(exc).__name__}: {exc})".splitlines()[0]) from None


def parse_window(text: str | None) -> tuple[float, float] | None:
    """``"7:10"``, ``"7:"`` or ``":3"`` (seconds) -> (t0, t1); None for None/empty."""
    if text is None or text == "":
        return None
    if ":" not in text:
        raise RunError(f"--window {text!r}: expected T0:T1 in seconds, e.g. 7:10 (either end may be empty)")
    a, _, b = text.partition(":")
    try:
        t0 = float(a) if a.strip() else -np.inf
        t1 = float(b) if b.strip() else np.inf
    except ValueError:
        raise RunError(f"--window {text!r}: expected T0:T1 in seconds, e.g. 7:10") from None
    if not t1 > t0:
        raise RunError(f"--window {text!r}: the end must be after the start")
    return t0, t1


def load_run(path: Path, window: tuple[float, float] | None = None) -> Run:
    """Open a run file; RunError if it is unreadable or holds no signals."""
    path = Path(path)
    try:
        with storage.open_read(path) as f:
            attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
            g = f["signals"]
            names = list(g)
            units = {k: str(g[k].attrs.get("units", "")) for k in names}
            origins = {k: str(g[k].attrs.get("origin", "")) for k in names}
            t = np.asarray(g["t"][()], dtype=np.float64) if "t" in g else np.zeros(0)
            stored = None
            if isinstance(f.get("plant_params"), h5py.Group):
                stored = {k: float(ds[()]) for k, ds in f["plant_params"].items()
                          if isinstance(ds, h5py.Dataset) and ds.shape == ()}
    except (OSError, KeyError) as exc:
        raise RunError(f"{path}: not a readable hydroservo run ({exc})") from None
    if t.size == 0:
        status, reason = attrs.get("status", "?"), attrs.get("reason", "")
        raise RunError(f"{path}: the run holds no signals (status {status}" + (f": {reason})" if reason else ")"))
    try:
        params, spring, settle = _settings(attrs, stored)
    except RunError as exc:
        raise RunError(f"{path}: {exc}") from None
    note = ""
    if window is not None:
        lo, hi = int(np.searchsorted(t, window[0], "left")), int(np.searchsorted(t, window[1], "right"))
        if hi - lo < 2:
            raise RunError(f"--window {window[0]:g}:{window[1]:g}: holds {max(hi - lo, 0)} samples of run "
                           f"{attrs.get('run_id', path.parent.name)} (its record is {t[0]:g} ... {t[-1]:g} s)")
    else:
        lo, hi = int(np.searchsorted(t, settle, "left")), t.size
        if settle <= 0 or hi - lo < 1:
            lo = 0
            note = "" if settle <= 0 else "settle time past the run's end: the whole record"
    return Run(path=path, attrs=attrs, names=names, units=units, origins=origins, params=params, spring=spring,
               settle_time=settle, t_all=t, lo=lo, hi=hi, window_note=note)


def decimate(t: np.ndarray, y: np.ndarray, buckets: int = 2000) -> tuple[np.ndarray, np.ndarray]:
    """Min/max decimation: per bucket of samples keep its minimum and its maximum, in time order,
    so every peak survives and a line of any length costs about 2*buckets points."""
    n = y.size
    if n <= 4 * buckets:
        return t, y
    size = n // buckets
    m = size * buckets
    Y = y[:m].reshape(buckets, size)
    if np.isnan(Y.max()):   # NaN somewhere: keep the finite extremes (one pass to find out)
        imin = np.argmin(np.where(np.isnan(Y), np.inf, Y), axis=1)
        imax = np.argmax(np.where(np.isnan(Y), -np.inf, Y), axis=1)
    else:
        imin = np.argmin(Y, axis=1)
        imax = np.argmax(Y, axis=1)
    base = np.arange(buckets) * size
    idx = np.empty(2 * buckets, dtype=np.int64)
    idx[0::2] = base + np.minimum(imin, imax)
    idx[1::2] = base + np.maximum(imin, imax)
    if m < n:
        tail = np.arange(m, n)
        idx = np.concatenate([idx, tail[[int(np.nanargmin(y[m:])) if np.isfinite(y[m:]).any() else 0,
                                         int(np.nanargmax(y[m:])) if np.isfinite(y[m:]).any() else 0]]])
        idx.sort(kind="stable")
    return t[idx], y[idx]


__all__ = ["Run", "RunError", "load_run", "parse_window", "decimate"]
