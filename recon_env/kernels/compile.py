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

Compiled code is cached on disk, in the directory :data:`CACHE_DIR` chosen once at import:

1. ``NUMBA_CACHE_DIR`` if the user set it (numba's own convention);
2. else the package's ``recon_env/kernels/__pycache__`` if it is writable (a checkout, an
   ordinary install);
3. else a per-user cache, ``$XDG_CACHE_HOME/recon-env`` (``~/.cache/recon-env`` without
   ``XDG_CACHE_HOME``), if it can be created and written (a read-only install);
4. else ``recon-env-<user>`` in the system's temporary directory (:func:`tempfile.gettempdir`);
5. else nowhere: the kernels are compiled in every process (slow imports, same results).

Importing never fails for want of a writable directory. The cache of a kernel is stale as soon
as any source file of this package changes (numba alone would only notice a change in the
file that defines the kernel, not in the equations it inlines from the other modules).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

try:
    import numba
    from numba.core import caching as _caching
except ImportError as exc:  # pragma: no cover - numba is a dependency of the package
    raise ImportError(
        "recon-env needs numba (a dependency of the package, pinned in constraints.txt): "
        "install it with `pip install -c constraints.txt -e .` or `pip install numba`"
    ) from exc

import numpy as np

from recon_env import threads  # the policy: which build, how many threads

_PACKAGE_DIR = Path(__file__).resolve().parent


def _writable(path: Path) -> bool:
    """Whether ``path`` exists or can be created, and a file can be written in it."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
    except OSError:
        return False
    return True


def _user_name() -> str:
    try:
        return str(os.getuid())
    except AttributeError:  # pragma: no cover - Windows
        return os.environ.get("USERNAME", "user")


def choose_cache_dir() -> Path | None:
    """The directory the compiled kernels are cached in (see the module docstring), or None
    when no candidate is writable."""
    tag = hashlib.sha1(str(_PACKAGE_DIR).encode()).hexdigest()[:12]  # one per install
    user = os.environ.get("NUMBA_CACHE_DIR")
    if user:
        return Path(user).expanduser() / f"recon_env_kernels_{tag}"
    candidates = [_PACKAGE_DIR / "__pycache__"]
    xdg = os.environ.get("XDG_CACHE_HOME")
    home = Path(xdg) if xdg else Path("~").expanduser() / ".cache"
    candidates.append(home / "recon-env" / tag)
    candidates.append(Path(tempfile.gettempdir()) / f"recon-env-{_user_name()}" / tag)
    for path in candidates:
        if _writable(path):
            return path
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

_OPTIONS: dict[str, Any] = {"cache": CACHE_DIR is not None, "nogil": True, "error_model": "numpy"}
jit = numba.njit(**_OPTIONS)  # scalar equations (LLVM inlines them into the kernels)
# Helpers that take arrays are inlined by numba itself: a call with array arguments would
# pay reference counting on every array, which costs more than the arithmetic here.
jit_inline = numba.njit(inline="always", **_OPTIONS)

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

    ``kernel(batch, *args)`` runs the build :class:`recon_env.threads.Dispatch` chooses (the
    serial one below ``PARALLEL_MIN_BATCH`` environments or with one thread);
    ``kernel.call(batch, args)`` is the same with the arguments in one tuple.

    The serial build of a kernel that allocates nothing is compiled without numba's
    reference counting (``_nrt=False``): every helper it inlines (:data:`jit_inline`) binds
    its array arguments to new variables, and numba increments and decrements the count of
    each, atomically, on every call, which LLVM's pruning cannot remove around the loops of a
    whole environment's step (about 30 pairs per environment in :data:`advance_kernel`, half
    its serial time). The parallel build has none: numba passes a ``prange`` body's arrays
    to its gufunc uncounted. A kernel that allocates scratch arrays (``np.empty``) needs the
    counts: :meth:`allocating` keeps them. The arithmetic is the same either way.
    """

    def __init__(self, fn: Callable, *, allocates: bool = False) -> None:
        self.__doc__, self.__name__ = fn.__doc__, fn.__name__
        serial = _OPTIONS if allocates else {**_OPTIONS, "_nrt": False}
        self.serial = numba.njit(**serial)(fn)
        self.parallel = numba.njit(parallel=True, **_OPTIONS)(_twin(fn))
        self.dispatch = threads.Dispatch(fn.__name__)

    @classmethod
    def allocating(cls, fn: Callable) -> Kernel:
        """:class:`Kernel` for a kernel that allocates arrays (reference counting kept)."""
        return cls(fn, allocates=True)

    def __call__(self, batch: int, *args: Any) -> Any:
        return self.call(batch, args)

    def call(self, batch: int, args: tuple) -> Any:
        """``kernel(batch, *args)``. The simulator's per-step calls use this form: the tuple
        they build is handed to numba as it is, not packed again (about 0.3 us of a
        40-argument call, a few percent of a B = 1 step)."""
        if batch < PARALLEL_MIN_BATCH:  # no policy to ask (a B = 1 step pays nothing more)
            return self.serial(*args)
        return self.dispatch(self.serial, self.parallel, batch, args)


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


@jit
def _chunk(c, n):
    """Rows [start, stop) of chunk c of :func:`_chunks` (n)."""
    nc = _chunks(n)
    return c * n // nc, (c + 1) * n // nc
