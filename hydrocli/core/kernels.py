"""The compiled kernels' start-up: their on-disk cache, keyed per module, and a compile notice.

**Cache key per kernel module.**  numba caches each ``@njit(cache=True)`` kernel with a
"source stamp" of the kernel's own file (numba 0.68: a hash of its bytes) and recompiles when
the stamp changes.  A kernel that calls a kernel of another module, or reads a constant
defined elsewhere, embeds that code or value; editing the other module does not change the
caller's stamp, so numba would load stale machine code (numba #6845, ECOSYSTEM.md).  Here the
stamp of every kernel in ``hydrocli/<m>.py`` is instead a hash of ``<m>.py`` *and of every
hydrocli module it imports, transitively* (import statements at module and function level,
plus the packages' ``__init__.py`` files that importing it runs).  An edit
therefore recompiles exactly the kernels of the edited module and of the modules that import
it, directly or not; every other kernel loads from the cache (tests/test_kernel_cache.py).

It is installed as numba's first cache locator (``CacheImpl._locator_classes``) right after
``numba.core.caching`` is imported, so nothing about numba is imported before a command needs
it.  Where that is not possible (the user set ``NUMBA_CACHE_LOCATOR_CLASSES``, or a numba
without that hook), the cache falls back to one folder keyed by a hash of the whole package:
always correct, but any edit recompiles everything.  ``NUMBA_CACHE_DIR`` sets the folder.

**Variants.**  A kernel generic over a part (``@generic``: the integrator, substeps: auto, the
sim backend's and the continuous closed loop's kernels are generic over the plant) is compiled
once per binding by ``variant``: the kernel's own code over its module's globals with the part
bound (``plant.derivatives`` is the plant's kernel, compiled in).  No closures and no branch
on a part code; each variant has its own cache files (its qualified name names the part) and a
stamp over the module's and the part's keys.

**The compiled tick.**  ``tick_runner`` composes the engine's one tick function
(``hydrocli.run.engine.ticks``) with the parts' kernels (a ``Kernel`` each: sample, step, advance,
with the role's fixed signature, ``SIGNATURES``: the part's arrays come as one NamedTuple
built by keyword) into one cached kernel.  numba cannot cache a function that takes other
kernels as arguments (a new compile in every process), so the composition is a small generated
module that imports the three kernels as ``sample``, ``step`` and ``advance`` and binds them to
``ticks`` (``engine.bind_tick``), written once under the kernel cache (``ticks/``, by
``hydrocli.core.files.atomic_write``) with a file name keyed by the modules it composes (their
``module_key``s, a variant's over its module and part): an edit to any of them, or to the
engine, makes a new composition; otherwise a warm process loads it from numba's cache like any
kernel.

**Compile notice.**  A compile of every kernel takes 6-13 s on 2 cores; ``compile_notice``
prints one line when numba starts compiling (its ``numba:compile`` event fires only on a cache
miss), so a terminal user knows why a first run is slow.
"""

from __future__ import annotations

import functools
import hashlib
import os
import re
import sys
import types
from collections import namedtuple
from collections.abc import Callable
from pathlib import Path

from hydrocli.core import jit
from hydrocli.core.files import atomic_write

try:
    import fcntl
except ImportError:  # (not on Windows: numba's cache index is then not locked, as numba has it)
    fcntl = None

PACKAGE = Path(__file__).resolve().parent.parent  # hydrocli/ (this file is hydrocli/core/kernels.py)
NOTICE = ("compiling the numerical kernels (first run after install or after a source edit; "
          "about 10 s, cached afterwards) ...")


# ---------------------------------------------------------------- dependency keys


def _module_file(dotted: str) -> Path | None:
    """hydrocli.a.b -> PACKAGE/a/b.py or PACKAGE/a/b/__init__.py, if it exists."""
    parts = dotted.split(".")
    if parts[0] != PACKAGE.name:
        return None
    base = PACKAGE.joinpath(*parts[1:])
    for f in (base.with_suffix(".py"), base / "__init__.py"):
        if f.is_file():
            return f
    return None


def _package_inits(f: Path) -> list[Path]:
    """The __init__.py files Python runs to import the module in file f."""
    out, d = [], f.parent
    while d == PACKAGE or PACKAGE in d.parents:
        if (d / "__init__.py").is_file():
            out.append(d / "__init__.py")
        d = d.parent
    return out


#: an import statement naming hydrocli (or a relative one), at any indentation; the names after
#: ``import`` matter for ``from package import submodule``.  A regex, not ``ast``: 50x faster at
#: start-up, and where it over-matches (an import quoted in a docstring) it only adds a dependency.
_IMPORT = re.compile(r"^[ \t]*(?:from[ \t]+(\.+[\w.]*|hydrocli[\w.]*)[ \t]+import[ \t]+(\([^)]*\)|[^\n#]*)"
                     r"|import[ \t]+(hydrocli[\w.]*))", re.M)


@functools.lru_cache(maxsize=None)
def _source(f: Path) -> bytes:
    return f.read_bytes()


@functools.lru_cache(maxsize=None)
def _imports(f: Path) -> frozenset[Path]:
    """hydrocli files imported anywhere in f (absolute or relative imports)."""
    pkg = list(f.relative_to(PACKAGE.parent).parts[:-1])  # the package f belongs to
    names: list[str] = []
    for m in _IMPORT.finditer(_source(f).decode("utf-8")):
        if m.group(3):
            names.append(m.group(3))
            continue
        mod = m.group(1)
        if mod.startswith("."):
            level = len(mod) - len(mod.lstrip("."))
            rest = mod[level:]
            mod = ".".join(pkg[:len(pkg) - level + 1] + ([rest] if rest else []))
        names.append(mod)
        for alias in m.group(2).strip("() \t").replace("\n", ",").split(","):
            alias = alias.split(" as ")[0].strip()
            if alias.isidentifier():
                names.append(f"{mod}.{alias}")
    out: set[Path] = set()
    for n in names:
        # a dotted import runs every package on the way: hydrocli.model.plants.detailed -> hydrocli.model.plants
        parts = n.split(".")
        for i in range(1, len(parts) + 1):
            g = _module_file(".".join(parts[:i]))
            if g is not None:
                out.add(g)
    return frozenset(out)


@functools.lru_cache(maxsize=None)
def module_key(f: Path) -> str:
    """sha256 over the source of f and of every hydrocli file it imports, transitively."""
    f = f.resolve()
    seen, todo = set(), [f, *_package_inits(f)]
    while todo:
        g = todo.pop()
        if g in seen:
            continue
        seen.add(g)
        todo.extend(_imports(g) - seen)
    h = hashlib.sha256()
    for g in sorted(seen):
        h.update(g.relative_to(PACKAGE).as_posix().encode() + b"\0")
        h.update(_source(g) + b"\0")
    return h.hexdigest()


def package_key() -> str:
    """sha256 over every source file of the package (the fallback cache key)."""
    h = hashlib.sha256()
    for f in sorted(PACKAGE.rglob("*.py")):
        h.update(f.relative_to(PACKAGE).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()


# ---------------------------------------------------------------- numba hook


def _install(caching, base: str) -> bool:
    """Put a locator stamping hydrocli kernels with ``module_key`` first in numba's list."""
    Base = getattr(caching, "_CacheLocator", None)
    impl = getattr(caching, "CacheImpl", None)
    if Base is None or not isinstance(getattr(impl, "_locator_classes", None), list):
        return False

    # one tree per checkout of the package (as numba keys its own folders by the source folder),
    # so two checkouts never invalidate each other's kernels
    tree = hashlib.sha1(str(PACKAGE).encode()).hexdigest()[:16]

    #: per source file: its cache folder, once found writable (None: not a hydrocli file or not
    #: writable); the ~60 kernels of a run are decorated at import, so this is looked up once a module
    folders: dict[str, str | None] = {}

    class KernelLocator(Base):
        """Cache of a hydrocli kernel: <base>/<checkout>/<module path>/, stamped with its module's key."""

        def __init__(self, py_func, py_file, cache_path):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self._cache_path = cache_path
            #: a kernel's variant (``variant``): (a hash of its binding, its stamp)
            self._variant = getattr(py_func, "__kernel_variant__", None)

        def get_cache_path(self):
            return self._cache_path

        def get_source_stamp(self):
            if self._variant is not None:
                return self._variant[1]
            return module_key(Path(self._py_file))

        def get_disambiguator(self):
            if self._variant is not None:
                return f"{self._lineno}-{self._variant[0]}"
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):
            if py_file not in folders:
                try:
                    rel = Path(py_file).resolve().relative_to(PACKAGE).with_suffix("")
                    folders[py_file] = os.path.join(base, tree, *rel.parts)
                    cls(py_func, py_file, folders[py_file]).ensure_cache_path()
                except (ValueError, OSError):
                    folders[py_file] = None  # not a hydrocli kernel, or no cache: numba's own locators
            if folders[py_file] is None:
                return None
            return cls(py_func, py_file, folders[py_file])

    if not any(getattr(c, "__name__", "") == "KernelLocator" for c in impl._locator_classes):
        impl._locator_classes.insert(0, KernelLocator)
    return True


def _lock_index_files(caching) -> None:
    """numba's cache index of a kernel (``IndexDataCacheFile``) is read, changed and written back
    whole by ``save``, which writes the overload's data file after it.  Two processes saving two
    overloads of one kernel at once (two workers compiling a fresh cache) can so lose one entry
    (14 of 40 such pairs, measured), or leave the index naming a data file the other process
    wrote for another overload; a ``load`` between a save's index and its data reads whatever
    data file was there.  Here ``save`` holds an exclusive ``flock`` of the index's lock file
    (``<index>.lock``, beside it) and ``load`` a shared one, so each save is whole when another
    save or a load sees the index.  Without ``fcntl`` (Windows) numba's own behaviour stays."""
    cls = getattr(caching, "IndexDataCacheFile", None)
    if fcntl is None or cls is None or getattr(cls, "_hydrocli_locked", False):
        return
    save, load = cls.save, cls.load

    class _Held:
        def __init__(self, path: str, how: int):
            self.path, self.how, self.f = path + ".lock", how, None

        def __enter__(self):
            try:
                self.f = open(self.path, "a")
                fcntl.flock(self.f.fileno(), self.how)
            except OSError:  # (a read-only cache folder: numba's own behaviour)
                if self.f is not None:
                    self.f.close()
                self.f = None
            return self

        def __exit__(self, *exc):
            if self.f is not None:
                self.f.close()  # (closing the file releases its lock)

    def locked_save(self, key, data):
        with _Held(self._index_path, fcntl.LOCK_EX):
            return save(self, key, data)

    def locked_load(self, key):
        with _Held(self._index_path, fcntl.LOCK_SH):
            return load(self, key)

    cls.save, cls.load, cls._hydrocli_locked = locked_save, locked_load, True


class _AfterImport:
    """A one-shot import hook: runs ``before(module)`` and ``then(module)`` around the execution
    of the module ``name``."""

    def __init__(self, name: str, then: Callable, before: Callable | None = None):
        self.name, self.then, self.before = name, then, before

    def find_spec(self, fullname, path, target=None):
        if fullname != self.name:
            return None
        sys.meta_path.remove(self)
        import importlib.util

        spec = importlib.util.find_spec(fullname)
        if spec is None or spec.loader is None:
            return spec
        real, then, before = spec.loader, self.then, self.before

        class _Loader:
            def create_module(self, spec):
                return real.create_module(spec)

            def exec_module(self, module):
                if before is not None:
                    before(module)
                try:
                    real.exec_module(module)
                finally:
                    then(module)

        spec.loader = _Loader()
        return spec


def _hook(name: str, then: Callable, before: Callable | None = None) -> None:
    """``_AfterImport(name, ...)`` first on the import path, unless ``name`` is imported already
    (then nothing: the module ran without it) or the hook is there."""
    if name not in sys.modules and not any(isinstance(h, _AfterImport) and h.name == name for h in sys.meta_path):
        sys.meta_path.insert(0, _AfterImport(name, then, before))


def _blas_probe_without_scipy_linalg() -> None:
    """numba's setup of its target (the first kernel a process compiles or loads) imports
    ``numba.np.arraymath``, whose module-level BLAS probe (``ensure_blas``) imports
    ``scipy.linalg.cython_blas``, that is, all of scipy.linalg: about 0.08 s of CPU in every
    process, for the BLAS that ``np.dot`` in a kernel would call.  No kernel of the package
    calls BLAS.  While that module executes, the probe only finds scipy.linalg (the same
    answer: scipy is a dependency); afterwards both names are numba's own function again, so a
    kernel that does use BLAS imports scipy.linalg, and gets numba's integer-width check, when
    it is compiled, as numba does it anyway."""
    def before(_arraymath) -> None:
        try:
            import numba.np.linalg as linalg  # (arraymath's own first import of it, made here)
        except Exception:  # noqa: BLE001 - another numba: arraymath runs as it is
            return
        if not callable(getattr(linalg, "ensure_blas", None)):
            return
        real = linalg.ensure_blas

        def probe() -> None:
            import importlib.util

            if importlib.util.find_spec("scipy.linalg") is None:
                raise ImportError("scipy 0.16+ is required for linear algebra")

        probe.real = real
        linalg.ensure_blas = probe

    def then(arraymath) -> None:
        linalg = sys.modules.get("numba.np.linalg")
        real = getattr(getattr(linalg, "ensure_blas", None), "real", None)
        if real is not None:
            linalg.ensure_blas = real
            if getattr(arraymath, "ensure_blas", None) is not real:
                arraymath.ensure_blas = real

    _hook("numba.np.arraymath", then, before)


#: where generated compositions go (set by ``setup_cache``)
_GENERATED: list[Path] = []


def setup_cache(version: str) -> None:
    """Called by hydrocli/__init__: per-module keys if possible, else one package-keyed folder."""
    env = os.environ
    root = Path(env["NUMBA_CACHE_DIR"]) if "NUMBA_CACHE_DIR" in env else \
        Path(env.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "hydroservo"
    base = root / f"kernels-{version}"
    try:
        base.mkdir(parents=True, exist_ok=True)
    except OSError:  # a read-only home: cache in the temp folder instead
        import tempfile  # (here, and no typing nor dataclasses in this module: the package's import stays light)

        root = Path(tempfile.gettempdir()) / "hydroservo"
        base = root / f"kernels-{version}"

    def fallback() -> None:
        if "NUMBA_CACHE_DIR" in env:  # the user's folder, as numba uses it
            return
        cache = str(root / f"numba-{version}-{package_key()[:16]}")
        env["NUMBA_CACHE_DIR"] = cache
        numba = sys.modules.get("numba")
        if numba is not None:  # numba read the environment when it was imported
            numba.config.CACHE_DIR = cache

    _GENERATED[:] = [base / hashlib.sha1(str(PACKAGE).encode()).hexdigest()[:16] / "ticks"]
    own_locator = not env.get("NUMBA_CACHE_LOCATOR_CLASSES")
    if not own_locator:
        fallback()

    def then(caching) -> None:
        if own_locator and not _install(caching, str(base)):
            fallback()
        _lock_index_files(caching)

    _blas_probe_without_scipy_linalg()
    caching = sys.modules.get("numba.core.caching")
    if caching is not None:
        then(caching)
    else:
        _hook("numba.core.caching", then)


# ---------------------------------------------------------------- the compiled tick


# ---------------------------------------------------------------- variants


def generic(**options):
    """Mark a kernel generic over the parts its module binds per variant (the module's
    ``GENERIC``, e.g. ``("plant",)``): the function stays plain Python here, and ``variant``
    compiles it with ``njit(**options)`` once per binding.  Another module calls it through its
    module (``integrator.advance``, which a variant rebinds), never by a name imported from it."""

    def mark(fn):
        fn.__kernel_options__ = options
        return fn

    return mark


def _file_key(module) -> str:
    """The cache key of a module: ``module_key`` in the package, a hash of its source outside it
    (a test's module), that of its module and parts for a variant (``variant``)."""
    parts = getattr(module, "__kernel_parts__", None)
    if parts is not None:
        return _variant_key(*parts)
    f = Path(module.__file__).resolve()
    try:
        f.relative_to(PACKAGE)
        return module_key(f)
    except ValueError:
        return hashlib.sha256(_source(f)).hexdigest()


def _variant_key(module: types.ModuleType, bind: dict) -> str:
    h = hashlib.sha256(_file_key(module).encode())
    for k, v in sorted(bind.items()):
        h.update(b"\0" + k.encode() + b"\0" + v.__name__.encode() + b"\0" + _file_key(v).encode())
    return h.hexdigest()


def variant(module: types.ModuleType, **bind: types.ModuleType) -> types.ModuleType:
    """``module``'s generic kernels for the parts ``bind`` names (``plant=detailed``).

    A namespace module ``<module>__<part>`` (in sys.modules, so a generated tick imports from it
    like from any module) with one compiled dispatcher per generic kernel, made from that
    kernel's own code (a traceback lands in its own source) over the module's globals in which
    the bound names are the given modules, every generic module the module names is that
    module's variant for the same parts, and every generic kernel is its variant.  So the
    integrator calls ``plant.derivatives`` and the plant's kernels are compiled in: no branch on
    a plant code, no closure.

    Each variant kernel has its own cache files: its qualified name is the kernel's with the
    parts' names (``advance__detailed``), which names numba's index file, so two processes that
    compile two variants at once never write into one cache index (numba keeps one index per
    function and rewrites it whole; two writers of different entries can leave an entry naming
    the other's machine code).  Its stamp (``KernelLocator``) hashes the module's and the
    parts' keys, so an edit to the plant recompiles its variants.
    """
    from numba import njit

    jit.ready()  # (the module's own kernels, which its generic ones call: dispatchers among the globals)
    tag = "_".join(v.__name__.rpartition(".")[2] for _, v in sorted(bind.items()))
    name = f"{module.__name__}__{tag}"
    ns = sys.modules.get(name)
    if ns is not None:
        if ns.__kernel_bind__ != {k: v.__name__ for k, v in bind.items()}:
            raise ValueError(f"{name}: a variant of another binding exists already")
        return ns
    over = tuple(getattr(module, "GENERIC", ()))
    if set(bind) != set(over):
        raise ValueError(f"{module.__name__} is generic over {over}, bound: {tuple(bind)}")
    key = _variant_key(module, bind)
    ns = types.ModuleType(name, f"{module.__name__}'s kernels for {', '.join(f'{k}={v.__name__}' for k, v in sorted(bind.items()))}"
                                f" (hydrocli.core.kernels.variant)")
    ns.__kernel_parts__, ns.__kernel_bind__ = (module, dict(bind)), {k: v.__name__ for k, v in bind.items()}
    g = dict(vars(module))
    g.update(bind)
    for attr, val in vars(module).items():  # the generic modules it calls: their variants
        sub = getattr(val, "GENERIC", None) if isinstance(val, types.ModuleType) else None
        if sub and val is not module:
            g[attr] = variant(val, **{k: bind[k] for k in sub})
    disamb = hashlib.sha1(repr(sorted(ns.__kernel_bind__.items())).encode()).hexdigest()[:8]
    for attr, fn in vars(module).items():
        opts = getattr(fn, "__kernel_options__", None)
        if opts is None or not isinstance(fn, types.FunctionType):
            continue
        vf = types.FunctionType(fn.__code__, g, fn.__name__, fn.__defaults__, fn.__closure__)
        vf.__qualname__, vf.__module__, vf.__doc__ = f"{fn.__qualname__}__{tag}", fn.__module__, fn.__doc__
        vf.__kernel_variant__ = (disamb, key)
        d = njit(**opts)(vf)
        g[attr] = d
        setattr(ns, attr, d)
    sys.modules[name] = ns
    return ns


# ---------------------------------------------------------------- the compiled tick


class Kernel(namedtuple("Kernel", ("module", "name", "args"))):
    """A part's compiled piece of the engine's tick: the numba function ``module.name`` (str,
    str) with the fixed signature of its role (``sample(k, a)``, ``step(k, y, r, r_dot, a)``,
    ``advance(k, u, a)``), and ``args(k0)``: ``a``, the part's NamedTuple of arrays and settings
    (built by keyword) for the ticks of the log block that starts at k0.  (A named tuple, not a
    dataclass: this module is imported by the package's ``__init__``, before the process entry
    starts a sweep's fork server, and ``dataclasses`` imports ``inspect``, 10-15 ms.)"""

    __slots__ = ()


#: the parameter names of each role's kernel (the contract tests check every part's)
SIGNATURES = {"sample": ("k", "a"), "step": ("k", "y", "r", "r_dot", "a"), "advance": ("k", "u", "a")}

_TEMPLATE = '''"""Generated by hydrocli.core.kernels.tick_runner (do not edit): the engine's tick
(hydrocli.run.engine.ticks) over sample = {sample}, step = {step}, advance = {advance}.
Key {key}."""
from numba import njit

from {engine} import bind_tick
from {sm} import {sn} as sample
from {cm} import {cn} as step
from {am} import {an} as advance

_ticks = bind_tick(sample, step, advance)
# a name of its own: numba names machine code by module, qualified name, argument types and a
# per-process counter, so two compositions over the same argument types compiled in two
# processes could otherwise define one symbol twice when a third process loads both
_ticks.__qualname__ = "ticks_{key}"
_ticks = njit(_ticks)


@njit(cache=True)
def run(S, C, A, k0, j0, j1, r, rd, lim, u_log, at):
    """Ticks k0+j0 .. k0+j1-1 of the block at k0 (hydrocli.run.engine.ticks), cached."""
    return _ticks(S, C, A, k0, j0, j1, r, rd, lim, u_log, at)
'''

_RUNNERS: dict[tuple, Callable] = {}


def tick_runner(sample: Kernel, step: Kernel, advance: Kernel) -> Callable:
    """The cached compiled tick ``run(S, C, A, k0, j0, j1, r, rd, lim, u_log, at)`` over the three
    kernels (see the module docstring), where S, C, A are the kernels' ``args``."""
    import importlib
    import importlib.util

    names = ((sample.module, sample.name), (step.module, step.name), (advance.module, advance.name))
    run = _RUNNERS.get(names)
    if run is not None:
        return run
    jit.ready()  # (the generated module imports the kernels by name: dispatchers, not deferred ones)
    h = hashlib.sha256()
    for mod in sorted({"hydrocli.run.engine", *(m for m, _ in names)}):
        h.update(mod.encode() + b"\0" + _file_key(importlib.import_module(mod)).encode())
    # (the module names are formatted in, so this file's own import scan does not see them)
    text = _TEMPLATE.format(engine="hydrocli.run.engine", sample=".".join(names[0]), step=".".join(names[1]),
                            advance=".".join(names[2]), sm=names[0][0], sn=names[0][1], cm=names[1][0],
                            cn=names[1][1], am=names[2][0], an=names[2][1], key="{key}")
    h.update(text.encode())
    key = h.hexdigest()[:20]
    text = text.replace("{key}", key)
    import tempfile  # (here: see setup_cache)

    folder = _GENERATED[0] if _GENERATED else Path(tempfile.gettempdir()) / "hydroservo" / "ticks"
    f = folder / f"tick_{key}.py"
    if not f.is_file() or _source_text(f) != text:
        try:
            folder.mkdir(parents=True, exist_ok=True)
            atomic_write(f, text, durable=False)  # whole or not at all: other processes may be reading it
        except OSError:  # an unwritable cache: a private temp copy (compiled, not cached)
            f = Path(tempfile.mkdtemp(prefix="hydroservo-tick-")) / f.name
            f.write_text(text)
    name = f"hydrocli._tick_{key}"
    spec = importlib.util.spec_from_file_location(name, f)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    _RUNNERS[names] = module.run
    return module.run


def _source_text(f: Path) -> str:
    try:
        return f.read_text()
    except OSError:
        return ""


# ---------------------------------------------------------------- notice


def compile_notice(say: Callable[[str], None]) -> Callable[[], None]:
    """Call ``say(NOTICE)`` once, when numba next starts compiling; returns a function that
    removes the listener again."""
    from numba.core import event

    class _Once(event.Listener):
        shown = False

        def on_start(self, ev):
            if not self.shown:
                self.shown = True
                say(NOTICE)

        def on_end(self, ev):
            pass

    listener = _Once()
    event.register("numba:compile", listener)
    return lambda: event.unregister("numba:compile", listener)
