"""Fixtures shared by the test modules."""

import builtins
import pickle
import re

import pytest

_PRINT = builtins.print  # as the session started


class _Payload:
    """Unpickling it writes a marker file (what a hostile pickle would do, harmlessly)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('ran')",))


@pytest.fixture
def hostile_pickle():
    """``hostile_pickle(marker)``: the bytes of a pickle that writes the file ``marker`` when
    it is loaded."""
    return lambda marker: pickle.dumps(_Payload(marker))


@pytest.fixture(autouse=True)
def _builtins_print_kept():
    """Ray's progress bars replace ``builtins.print`` in the process that shows them
    (ray.experimental.tqdm_ray, RAY_TQDM_PATCH_PRINT), and numba cannot compile a kernel that
    reaches a Python-level ``print`` (numba.get_num_threads has one): a Ray test must not
    change what later tests compile. Restored after every test."""
    yield
    builtins.print = _PRINT


#: the line that marks every test of a module slow (at the start of a line, as ruff formats it)
_SLOW_MODULE = re.compile(r"^pytestmark = pytest\.mark\.slow$", re.MULTILINE)


def _deselects_slow(config) -> bool:
    """Whether ``-m`` deselects every test marked slow, whatever its other markers (``-m "not
    slow"``, ``make test-fast``)."""
    expr = config.getoption("markexpr", "")
    if not expr:
        return False
    try:
        from _pytest.mark.expression import Expression  # pytest's own parser of -m
    except ImportError:  # pragma: no cover - another pytest: every module is collected
        return False
    try:
        compiled = Expression.compile(expr)
    except Exception:  # pytest reports the bad expression itself
        return False
    return not any(
        compiled.evaluate(lambda name, /, **kw: name == "slow" or others)  # noqa: B023
        for others in (False, True)
    )


def pytest_ignore_collect(collection_path, config):
    """Under ``-m "not slow"`` a module marked slow as a whole (its source has the line
    ``pytestmark = pytest.mark.slow``) is not imported at all: every one of its tests would be
    deselected, and importing Ray RLlib or BenchMARL alone takes seconds of the fast lane.
    (Its tests are then not counted as deselected.)"""
    module = collection_path.suffix == ".py" and collection_path.name.startswith("test_")
    if module and _deselects_slow(config):
        return bool(_SLOW_MODULE.search(collection_path.read_text("utf-8"))) or None
    return None
