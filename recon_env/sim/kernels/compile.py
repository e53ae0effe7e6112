"""How the kernels are compiled: the jit decorators, their options, the cache, :class:`Kernel`.

Every equation is a scalar function compiled with :data:`jit` (LLVM inlines it into the
kernels); helpers that take arrays use :data:`jit_inline` (inlined by numba itself: a call with
array arguments would pay reference counting on every array, which costs more than the
arithmetic here). Batched kernels loop over a leading environment axis; :class:`Kernel`
compiles each twice from one source, serial (for small batches, where starting threads costs
more than it saves) and with ``prange`` over environments. Environments never share data, so
both give the same bits. No ``fastmath``: IEEE arithmetic as numpy's. ``error_model="numpy"``:
a division by zero gives inf/nan instead of raising (the equations guard every singular
denominator explicitly).

Compiled code is cached on disk, in the directory :data:`CACHE_DIR` chosen once at import
(:func:`choose_cache_dir`):

1. ``NUMBA_CACHE_DIR/recon_env_kernels_<tag>`` if the user set ``NUMBA_CACHE_DIR`` (numba's
   own convention; then that is the only candidate);
2. else the package's ``recon_env/sim/kernels/__pycache__`` (a checkout, an ordinary install);
3. else a per-user cache, ``$XDG_CACHE_HOME/recon-env/<tag>`` (``~/.cache/recon-env/<tag>``
   without ``XDG_CACHE_HOME``; a read-only install);
4. else ``recon-env-<uid>/<tag>`` in the system's temporary directory
   (:func:`tempfile.gettempdir`);
5. else nowhere: the kernels are compiled in every process (slow imports, same results).

``<tag>`` is a digest of the package's path (one cache per install).

**Who may write there.** numba's cache files are pickles, and loading one runs whatever it
was made to run (its index ``*.nbi`` is unpickled on every import of a kernel), so a cache
directory is trusted like the package's code. A candidate is used only if each directory from
its root down is safe (:func:`secure_dir`):

- the root (``NUMBA_CACHE_DIR``, the package folder, the cache home, the temporary directory)
  is a directory owned by this user or root, writable by group or others only with the sticky
  bit (as ``/tmp``: nobody else can rename or replace what is in it); if it is missing, it is
  created as below;
- every directory below it that recon-env creates is made with mode 0700, and every one,
  whether just made or already there, must be a real directory (``os.lstat``: no symbolic
  link), owned by this user and writable by nobody else (no group or other write bit);
- then a file must be creatable in it (a read-only install or file system fails here).

A candidate that fails is skipped (the reason is kept in :data:`CACHE_REFUSED`). A directory
made beforehand by another user (say a world-writable ``/tmp/recon-env-1000`` holding planted
index files) is therefore never read; recon-env does not repair or delete it. When a
candidate was refused for being unsafe and no other one could be used, or when the directory
``NUMBA_CACHE_DIR`` names is refused, one ``RuntimeWarning`` names the path and the reason,
and the kernels run uncached. Without ``os.getuid`` (Windows) the ownership rules do not apply.

An index or data file that cannot be read (empty, truncated, garbage, a pickle of another
type: an interrupted write, a full disk) is a cache miss, not an error: the kernel is
compiled again and the file overwritten (:class:`_KernelCache`). Each compilation of a function of
the package holds an exclusive lock on an empty ``<module>.<name>-<line>.lock`` file in that
directory (:func:`_compile_lock`: created with mode 0600, opened without following a link,
never read), so that processes sharing the cache compile each function once. Importing
never fails for want of a usable directory. The cache of a kernel is stale as soon as any
source file of this package changes (numba alone would only notice a change in the file that
defines the kernel, not in the equations it inlines from the other modules).
"""

from __future__ import annotations

import contextlib
import hashlib
import inspect
import os
import stat
import tempfile
import threading
import time
import types
import warnings
from collections import namedtuple
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

try:
    import numba
    import numba.core.event
    import numba.core.ir
    import numba.core.ir_utils
    import numba.core.sigutils
    from numba.core import caching as _caching
    from numba.core.compiler_lock import global_compiler_lock
except ImportError as exc:  # pragma: no cover - numba is a dependency of the package
    raise ImportError(
        "recon-env needs numba (a dependency of the package, pinned in constraints.txt): "
        "install it with `pip install -c constraints.txt -e .` or `pip install numba`"
    ) from exc

import numpy as np

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows: no compile locks (each process compiles)
    fcntl = None

from recon_env.sim import threads  # the policy: which build, how many threads

_PACKAGE_DIR = Path(__file__).resolve().parent

#: Candidates refused by the last :func:`choose_cache_dir`: path -> reason.
CACHE_REFUSED: dict[str, str] = {}


class UnsafeCacheDir(OSError):
    """A cache directory that another user could write into or replace (or a symbolic link
    in its place): never used (see the module docstring)."""


def _uid() -> int | None:
    getuid = getattr(os, "getuid", None)
    return getuid() if getuid is not None else None


def _check_root(path: Path) -> None:
    """The rule for a candidate's root, which recon-env did not create (stat follows a link:
    ``/tmp`` may be one)."""
    st = os.stat(path)
    if not stat.S_ISDIR(st.st_mode):
        raise NotADirectoryError(f"{path} is not a directory")
    uid = _uid()
    if uid is None:
        return
    if st.st_uid not in (uid, 0):
        raise UnsafeCacheDir(f"{path} is owned by uid {st.st_uid}, not by {uid} or root")
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH) and not st.st_mode & stat.S_ISVTX:
        raise UnsafeCacheDir(
            f"{path} is writable by others without the sticky bit "
            f"(mode {stat.S_IMODE(st.st_mode):04o}): they could replace its contents"
        )


def _check_own(path: Path) -> None:
    """The rule for a directory recon-env creates or reuses below a root."""
    st = os.lstat(path)
    if stat.S_ISLNK(st.st_mode):
        raise UnsafeCacheDir(f"{path} is a symbolic link")
    if not stat.S_ISDIR(st.st_mode):
        raise NotADirectoryError(f"{path} is not a directory")
    uid = _uid()
    if uid is None:
        return
    if st.st_uid != uid:
        raise UnsafeCacheDir(f"{path} is owned by uid {st.st_uid}, not by this user ({uid})")
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise UnsafeCacheDir(
            f"{path} is writable by group or others (mode {stat.S_IMODE(st.st_mode):04o})"
        )


def _make_own(path: Path) -> None:
    """``path`` created with mode 0700 if missing, then checked (:func:`_check_own`)."""
    with contextlib.suppress(FileExistsError):
        os.mkdir(path, 0o700)
    _check_own(path)


def secure_dir(root: Path, parts: tuple[str, ...], *, create_root: bool = True) -> Path:
    """``root/parts...`` checked (and created, mode 0700) by the rules of the module
    docstring, and a file created in it; raises :class:`UnsafeCacheDir` for an unsafe
    directory and OSError when it cannot be created or written. A missing ``root`` is
    created below its nearest existing ancestor (``create_root``), each new directory
    checked as one of recon-env's own."""
    root = Path(root)
    missing: list[Path] = []
    base = root
    while not os.path.lexists(base):
        if not create_root or base.parent == base:
            raise FileNotFoundError(f"{root} does not exist")
        missing.append(base)
        base = base.parent
    _check_root(base)
    for path in reversed(missing):
        _make_own(path)
    path = root
    for part in parts:
        path = path / part
        _make_own(path)
    tempfile.TemporaryFile(dir=path).close()
    return path


def _user_name() -> str:
    uid = _uid()
    return str(uid) if uid is not None else os.environ.get("USERNAME", "user")


def _tag(package_dir: Path) -> str:
    return hashlib.sha1(str(package_dir).encode()).hexdigest()[:12]  # one per install


def cache_candidates(package_dir: Path = _PACKAGE_DIR) -> list[tuple[Path, tuple[str, ...], bool]]:
    """The candidate directories, in order: (root, parts below it, whether the root may be
    created). Only ``NUMBA_CACHE_DIR`` when it is set."""
    tag = _tag(package_dir)
    user = os.environ.get("NUMBA_CACHE_DIR")
    if user:
        return [(Path(user).expanduser(), (f"recon_env_kernels_{tag}",), True)]
    xdg = os.environ.get("XDG_CACHE_HOME")
    home = Path(xdg) if xdg else Path("~").expanduser() / ".cache"
    return [
        (package_dir, ("__pycache__",), False),
        (home, ("recon-env", tag), True),
        (Path(tempfile.gettempdir()), (f"recon-env-{_user_name()}", tag), True),
    ]


def choose_cache_dir(package_dir: Path = _PACKAGE_DIR, *, warn: bool = True) -> Path | None:
    """The directory the compiled kernels are cached in (see the module docstring), or None
    when no candidate is safe and writable; the refused ones and why in
    :data:`CACHE_REFUSED`. ``warn``: one RuntimeWarning when an unsafe candidate leaves the
    kernels uncached, or when ``NUMBA_CACHE_DIR``'s directory is refused."""
    CACHE_REFUSED.clear()
    unsafe = []
    candidates = cache_candidates(package_dir)
    for root, parts, create_root in candidates:
        try:
            return secure_dir(root, parts, create_root=create_root)
        except UnsafeCacheDir as exc:
            CACHE_REFUSED[str(root.joinpath(*parts))] = str(exc)
            unsafe.append(str(exc))
        except OSError as exc:  # read-only, missing, a file in the way: not a threat
            CACHE_REFUSED[str(root.joinpath(*parts))] = f"{root.joinpath(*parts)}: {exc}"
    if warn and (unsafe or os.environ.get("NUMBA_CACHE_DIR")):
        warnings.warn(
            "recon-env: the compiled kernels are not cached (every process compiles them "
            f"again): {'; '.join(CACHE_REFUSED.values())}",
            RuntimeWarning,
            stacklevel=2,
        )
    return None


CACHE_DIR: Path | None = choose_cache_dir()


def _source_stamp() -> str:
    """A digest of every source file of the package (the cache's freshness)."""
    digest = hashlib.sha256()
    for path in sorted(_PACKAGE_DIR.glob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


class _KernelCacheLocator(_caching._CacheLocator):
    """numba's cache locator for the functions of this package: :data:`CACHE_DIR`, stamped
    with the digest of all its sources; other functions are left to numba's locators."""

    _stamp: str | None = None

    def __init__(self, py_func: Callable, py_file: str) -> None:
        self._lineno = py_func.__code__.co_firstlineno
        self._py_file = py_file  # numba's "cannot cache" warning names it

    def get_cache_path(self) -> str:
        return str(CACHE_DIR)

    def get_source_stamp(self) -> str:
        if _KernelCacheLocator._stamp is None:
            _KernelCacheLocator._stamp = _source_stamp()
        return _KernelCacheLocator._stamp

    def get_disambiguator(self) -> str:
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func: Callable, py_file: str) -> _KernelCacheLocator | None:
        module = str(getattr(py_func, "__module__", ""))
        if CACHE_DIR is None or not (module == __package__ or module.startswith(__package__ + ".")):
            return None
        return cls(py_func, py_file)


_impl = _caching.CompileResultCacheImpl
if _KernelCacheLocator not in _impl._locator_classes:
    _impl._locator_classes = [_KernelCacheLocator, *_impl._locator_classes]


class _KernelIndexFile(_caching.IndexDataCacheFile):
    """numba's index and data files of one function, where an index that cannot be read is
    empty (a miss: the kernel is compiled and the index written anew)."""

    def _load_index(self) -> dict:
        try:
            overloads = super()._load_index()
        except Exception as exc:  # empty, truncated, garbage, a pickle of something else
            _caching._cache_log("[cache] index %r unreadable, a miss: %r", self._index_path, exc)
            return {}
        return overloads if isinstance(overloads, dict) else {}


class _KernelCache(_caching.FunctionCache):
    """numba's cache of a function of this package (:class:`_KernelCacheLocator`), where a
    file that cannot be read or rebuilt is a miss instead of an error that every later
    process would hit too (see the module docstring)."""

    def __init__(self, py_func: Callable) -> None:
        super().__init__(py_func)
        self._cache_file = _KernelIndexFile(
            self._cache_path, self._impl.filename_base, self._impl.locator.get_source_stamp()
        )

    def load_overload(self, sig: Any, target_context: Any) -> Any:
        try:
            return super().load_overload(sig, target_context)
        except Exception as exc:  # a data file truncated or of another type
            _caching._cache_log("[cache] %s: cached data unreadable, a miss: %r", self._name, exc)
            return None


class _AheadTrigger(numba.core.event.Listener):
    """Starts the compile-ahead helper (:mod:`recon_env.sim.kernels.ahead`) at the first
    compilation of a function of this package (once per process)."""

    done = False  # (not unregistered: that would skip the next listener of this event)

    def on_start(self, event: numba.core.event.Event) -> None:
        if self.done:
            return
        module = str(getattr(event.data["dispatcher"].py_func, "__module__", ""))
        if not module.startswith(__package__ + "."):
            return
        from recon_env.sim.kernels import ahead

        ahead.start(CACHE_DIR)  # an unusable RECON_ENV_COMPILE_AHEAD raises, at each compilation
        self.done = True

    def on_end(self, event: numba.core.event.Event) -> None:
        pass


if CACHE_DIR is not None:
    numba.core.event.register("numba:compile", _AheadTrigger())

LOCK_WAIT_S = 300.0  # the longest wait for another process's compilation of a function
_LOCK_WAITS = [0.0]  # seconds this process waited for compile locks outside a compilation
_LOCK_DEPTH = threading.local()  # .n: the compile locks this thread is inside


@contextlib.contextmanager
def _compile_lock(dispatcher: Any) -> Iterator[None]:
    """Held while this process loads or compiles ``dispatcher``'s new signature: an
    exclusive ``flock`` on ``<CACHE_DIR>/<name>-<line>.lock`` (created with mode 0600, no
    link followed, never read), so that processes sharing a cache compile each function
    once: the second waits, then loads what the first saved. After :data:`LOCK_WAIT_S`, or
    where locking is not available, it compiles without the lock (the same code)."""
    if CACHE_DIR is None or fcntl is None:
        yield
        return
    fn = dispatcher.py_func
    path = CACHE_DIR / f"{fn.__module__}.{fn.__qualname__}-{fn.__code__.co_firstlineno}.lock"
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o600)
    except OSError:
        yield
        return
    try:
        start = time.monotonic()
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() - start > LOCK_WAIT_S:
                    break
                time.sleep(0.01)
            except OSError:  # a file system without locks
                break
        depth = getattr(_LOCK_DEPTH, "n", 0)
        if depth == 0:  # a wait inside a compilation is part of its time already
            _LOCK_WAITS[0] += time.monotonic() - start
        _LOCK_DEPTH.n = depth + 1
        try:
            yield
        finally:
            _LOCK_DEPTH.n = depth
    finally:
        os.close(fd)  # releases the lock


def _locked_compile(dispatcher: Any) -> Callable[[Any], Any]:
    """``dispatcher.compile`` under :func:`_compile_lock` for a signature not yet in this
    process (a compiled one returns at once, as before)."""
    compile_ = dispatcher.compile

    def compile(sig: Any) -> Any:
        args, _ = numba.core.sigutils.normalize_signature(sig)
        if tuple(args) in dispatcher.overloads:
            return compile_(sig)
        # numba's lock first, as numba takes it: a thread holding it to compile a caller
        # never waits for the file lock of a callee that another thread of this process
        # holds while it waits for numba's lock
        with global_compiler_lock, _compile_lock(dispatcher):
            return compile_(sig)

    return compile


def njit(**options: Any) -> Callable[[Callable], Any]:
    """``numba.njit(**options)`` whose dispatchers cache through :class:`_KernelCache` (the
    one way the functions of this package are compiled), each new signature compiled under
    :func:`_compile_lock`."""
    decorate = numba.njit(**options)

    def wrap(fn: Callable) -> Any:
        dispatcher = decorate(fn)
        cache = getattr(dispatcher, "_cache", None)  # absent under NUMBA_DISABLE_JIT
        if isinstance(cache, _caching.FunctionCache) and isinstance(
            cache._impl.locator, _KernelCacheLocator
        ):
            dispatcher._cache = _KernelCache(dispatcher.py_func)
            dispatcher.compile = _locked_compile(dispatcher)
        return dispatcher

    return wrap


_OPTIONS: dict[str, Any] = {"cache": CACHE_DIR is not None, "nogil": True, "error_model": "numpy"}
jit = njit(**_OPTIONS)  # scalar equations (LLVM inlines them into the kernels)
# Helpers that take arrays are inlined by numba itself: a call with array arguments would
# pay reference counting on every array, which costs more than the arithmetic here.
jit_inline = njit(inline="always", **_OPTIONS)

PARALLEL_MIN_BATCH = threads.PARALLEL_MIN_BATCH  # below this many environments: serial


def _twin(fn: Callable) -> Callable:
    """A copy of ``fn`` under another name, so numba caches its parallel build separately."""
    twin = types.FunctionType(
        fn.__code__, fn.__globals__, fn.__name__ + "_parallel", fn.__defaults__, fn.__closure__
    )
    twin.__qualname__ = fn.__qualname__ + "_parallel"
    return twin


class Kernel:
    """A batched kernel compiled from one source, serial and parallel over environments.

    ``kernel(batch, *args)`` runs the build :class:`recon_env.sim.threads.Dispatch` chooses (the
    serial one below ``PARALLEL_MIN_BATCH`` environments or with one thread);
    ``kernel.call(batch, args)`` is the same with the arguments in one tuple.

    The serial build of a kernel that allocates nothing is compiled without numba's
    reference counting (``_nrt=False``): every helper it inlines (:data:`jit_inline`) binds
    its array arguments to new variables, and numba increments and decrements the count of
    each, atomically, on every call, which LLVM's pruning cannot remove around the loops of a
    whole environment's step (about 30 pairs per environment in :data:`advance_kernel`, half
    its serial time). The parallel build is compiled the same way: inside the ``prange``
    body every array taken out of a structure (:func:`structure`) is counted the same, and
    there the counts are atomics on the meminfo all threads share, so each increment moves a
    cache line between the cores (measured in :data:`recon_env.sim.kernels.step.advance_kernel`
    at B = 256: 222 us a call on one thread and 200 us on two with the counts, 117 us and
    64 us without; its serial build 97-112 us). A kernel that allocates scratch arrays
    (``np.empty``), or whose ``prange`` loop is a reduction (numba allocates the partial
    results), needs the counts: :meth:`allocating` keeps them in both builds. The
    arithmetic is the same either way.
    """

    def __init__(self, fn: Callable, *, allocates: bool = False) -> None:
        self.__doc__, self.__name__ = fn.__doc__, fn.__name__
        #: the parameter names, in order (the state tables among them: params.state_block)
        self.params = tuple(inspect.signature(fn).parameters)
        #: whether the builds keep numba's reference counting (:meth:`allocating`)
        self.allocates = allocates
        options = _OPTIONS if allocates else {**_OPTIONS, "_nrt": False}
        self.serial = njit(**options)(fn)
        self.parallel = njit(parallel=True, **options)(_twin(fn))
        self.dispatch = threads.Dispatch(fn.__name__)

    @classmethod
    def allocating(cls, fn: Callable) -> Kernel:
        """:class:`Kernel` for a kernel that allocates arrays (reference counting kept)."""
        return cls(fn, allocates=True)

    def __call__(self, batch: int, *args: Any) -> Any:
        return self.call(batch, args)

    def entry(self, batch: int, args: tuple) -> Callable[..., Any]:
        """What runs ``kernel(batch, *args)`` for arguments of the types of ``args``: below
        ``PARALLEL_MIN_BATCH`` the serial build's :func:`compiled_entry`, above it the
        dispatching :meth:`call`. For callers whose argument types stay the same from call
        to call (:class:`recon_env.sim.core.ReconCore` keeps it until its next reset)."""
        if batch < PARALLEL_MIN_BATCH:
            return compiled_entry(self.serial, *args)
        return lambda *a: self.call(batch, a)

    def call(self, batch: int, args: tuple) -> Any:
        """``kernel(batch, *args)``. The simulator's per-step calls use this form: the tuple
        they build is handed to numba as it is, not packed again (about 0.3 us of a
        40-argument call, a few percent of a B = 1 step)."""
        if batch < PARALLEL_MIN_BATCH:  # no policy to ask (a B = 1 step pays nothing more)
            return self.serial(*args)
        return self.dispatch(self.serial, self.parallel, batch, args)


def compiled_entry(dispatcher: Any, *example: Any) -> Callable[..., Any]:
    """The compiled entry point of a numba function for the argument types of ``example``
    (compiled, or loaded from the cache, now): calling it skips the dispatcher's typing of
    every argument at every call (about 30 ns an argument: 1.4 us of a 42-argument kernel).
    For calls whose argument types are fixed by construction only (arrays with the dtypes,
    dimensions and layouts of ``example``, Python floats where it has floats). Without
    numba (``NUMBA_DISABLE_JIT``) the function itself."""
    if not hasattr(dispatcher, "overloads"):
        return dispatcher
    return dispatcher.compile(tuple(map(dispatcher.typeof_pyval, example)))


# ---------------------------------------------------------------------- named structures
_STRUCTURES: set[type] = set()  # the classes structure() made


def _is_structure(typ: Any) -> bool:
    return isinstance(typ, numba.types.BaseNamedTuple) and typ.instance_class in _STRUCTURES


def _alias_structures(instr: Any, args: Any, typemap: Any, *rest: Any) -> None:
    """numba's alias analysis (``ir_utils.alias_analysis_extensions``, run on every
    assignment before numba's own rules): an array taken out of a structure
    (``ugv.ugv_pos``, ``nxt.ugv``) may be an argument's. numba's own rule sees that only when
    it has already met the structure's construction, which in a ``prange`` body depends on
    the order of the blocks; without it a write through ``group.field[...]`` inside a
    parallel loop is taken for a write into a temporary and dropped as dead code. Then the
    previous extension, if another package registered one."""
    arg_aliases = rest[-1]  # a dict where a parfor's dead-code pass re-runs the analysis
    expr = instr.value
    if (
        isinstance(arg_aliases, set)
        and typemap is not None
        and isinstance(expr, numba.core.ir.Expr)
        and expr.op == "getattr"
        and _is_structure(typemap.get(expr.value.name))
        and not numba.core.ir_utils.is_immutable_type(instr.target.name, typemap)
    ):
        arg_aliases.add(instr.target.name)
    if _PREVIOUS_ALIAS is not None:
        _PREVIOUS_ALIAS(instr, args, typemap, *rest)


_EXTENSIONS = numba.core.ir_utils.alias_analysis_extensions
_PREVIOUS_ALIAS = _EXTENSIONS.get(numba.core.ir.Assign)
if getattr(_PREVIOUS_ALIAS, "__name__", "") == "_alias_structures":  # pragma: no cover - reload
    _PREVIOUS_ALIAS = None
_EXTENSIONS[numba.core.ir.Assign] = _alias_structures


def structure(typename: str, fields: tuple[str, ...], module: str) -> type:
    """A namedtuple class ``typename`` of ``fields`` that the kernels build and pass to their
    helpers; a write into one of its arrays inside a parallel kernel's ``prange`` body
    reaches the array (:func:`_alias_structures`)."""
    cls = namedtuple(typename, fields, module=module)
    _STRUCTURES.add(cls)
    return cls


@jit
def graph_index(b, G):
    """Index into graph arrays of leading length G (1: shared, B: per environment)."""
    return np.int64(b) if G > 1 else np.int64(0)


@jit
def _chunks(n):
    """Number of contiguous work chunks over n rows (each allocates its scratch once): enough
    for the threads of a parallel build to share the rows, few enough that the scratch
    allocations stay negligible (64 chunks cost about 10 % of the fused pass at B = 256)."""
    return min(n, 16)


def scratch_rows(n: int, width: int) -> np.ndarray:
    """Scratch for a kernel that works in :func:`_chunks` (n) chunks: one row of ``width``
    floats per chunk (contents undefined), so that the kernel allocates nothing itself."""
    return np.empty((_chunks(n), width))


@jit
def check_scratch(scratch, n, width):
    """ValueError unless ``scratch`` has the rows and floats of :func:`scratch_rows` (n,
    width): a kernel's first statement, before its loop writes into it (the kernels run
    without bounds checks)."""
    if scratch.shape[0] < _chunks(n) or scratch.shape[1] < width:
        raise ValueError("scratch: fewer rows or floats than scratch_rows(n, width) gives")


@jit
def _chunk(c, n):
    """Rows [start, stop) of chunk c of :func:`_chunks` (n)."""
    nc = _chunks(n)
    return c * n // nc, (c + 1) * n // nc


# ---------------------------------------------------------------------- compile time
class CompileClock(numba.core.event.Listener):
    """The seconds numba spends compiling while it is installed (:func:`compile_clock`).

    ``total_s``: the wall time of the outermost compilations (a kernel's callees are
    compiled inside it); ``per_function``: the seconds of each function's own compilation,
    its callees' excluded, by ``module.qualname`` (the parallel build of a :class:`Kernel`
    is ``..._parallel``), summed over its signatures; ``count``: how many compilations;
    ``waited_s``: the time spent waiting for another process compiling a function this one
    needs (:func:`_compile_lock`; it then loads it). Loading a kernel from the disk cache is
    not a compilation (the time is not counted)."""

    def __init__(self) -> None:
        self.total_s = 0.0
        self.waited_s = 0.0
        self.per_function: dict[str, float] = {}
        self.count = 0
        self._stack: list[list[float]] = []

    @staticmethod
    def _name(event: numba.core.event.Event) -> str:
        fn = event.data["dispatcher"].py_func
        return f"{fn.__module__}.{fn.__qualname__}"

    def on_start(self, event: numba.core.event.Event) -> None:
        self._stack.append([time.perf_counter(), 0.0])

    def on_end(self, event: numba.core.event.Event) -> None:
        if not self._stack:  # installed while a compilation was under way
            return
        start, callees = self._stack.pop()
        wall = time.perf_counter() - start
        name = self._name(event)
        self.per_function[name] = self.per_function.get(name, 0.0) + wall - callees
        self.count += 1
        if self._stack:
            self._stack[-1][1] += wall
        else:
            self.total_s += wall


@contextlib.contextmanager
def compile_clock() -> Iterator[CompileClock]:
    """``with compile_clock() as clock:`` the compilations in the block, timed
    (:class:`CompileClock`); compilations are serialised by numba's compiler lock, so one
    clock sees those of every thread."""
    clock = CompileClock()
    waited = _LOCK_WAITS[0]
    try:
        with numba.core.event.install_listener("numba:compile", clock):
            yield clock
    finally:
        clock.waited_s = _LOCK_WAITS[0] - waited
