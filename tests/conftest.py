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


# ---------------------------------------------------------------------- pytest-xdist groups
def pytest_configure(config):
    """``pytest -n N`` (xdist's default ``--dist load``) schedules by the groups of
    :func:`xdist_groups` as ``--dist loadgroup`` does (``make test`` says so itself): without
    them a module's shared fixture (the documentation build, a Ray instance) would be built
    once in each worker, and Ray tests on two workers could meet (see :func:`xdist_groups`)."""
    if getattr(config.option, "dist", "no") == "load":
        config.option.dist = "loadgroup"


def xdist_groups(items) -> dict[str, str]:
    """``nodeid -> group`` for the tests that must run in one pytest-xdist worker, one after
    the other (``--dist loadgroup``); the other tests are spread one by one.

    - The tests that share a fixture of a wider scope than the function, defined in the
      tests (``scope="module"``: the documentation site, a training run, a Ray instance),
      are one group, named after where the fixture is defined: it is built once.
    - The tests marked ``ray`` (they start a Ray instance or run something that does) are
      one group, ``ray``, with every test that shares a fixture with one of them: while a
      ``ray.cluster_utils.Cluster`` is up (the Ray scaling benchmark's test), a Ray instance
      started without an address joins it instead, and ``ray.init(num_cpus=...)`` then
      fails (the docs' Ray tutorial and the Ray thread test now pass ``address="local"``;
      the group keeps that true for any Ray test, and keeps two instances from competing
      for the two cores): no two of them may overlap.

    Tests joined through a chain of shared fixtures are one group."""
    parent: dict[tuple, tuple] = {}

    def find(x: tuple) -> tuple:
        parent.setdefault(x, x)
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    def union(a: tuple, b: tuple) -> None:
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)

    ray = ("0 ray",)  # sorts first: a group holding it is named "ray"
    for item in items:
        node = ("2 test", item.nodeid)
        find(node)
        if item.get_closest_marker("ray") is not None:
            union(node, ray)
        info = getattr(item, "_fixtureinfo", None)
        for name in info.names_closure if info is not None else ():
            defs = info.name2fixturedefs.get(name)
            # baseid "": pytest's own and plugins' fixtures (tmp_path_factory, ...)
            if defs and defs[-1].scope != "function" and defs[-1].baseid:
                union(node, ("1 fixture", defs[-1].baseid, name))
    out = {}
    for item in items:
        root = find(("2 test", item.nodeid))
        if root == ray:
            out[item.nodeid] = "ray"
        elif root[0] == "1 fixture":
            out[item.nodeid] = root[1]  # the module (or folder) that defines the fixture
    return out


def pytest_collection_modifyitems(config, items):
    if not config.pluginmanager.hasplugin("xdist"):
        return  # no xdist_group marker to set (nor a worker to send it to)
    groups = xdist_groups(items)
    for item in items:
        if item.nodeid in groups and item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(groups[item.nodeid]))
