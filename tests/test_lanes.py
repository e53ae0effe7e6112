"""The test lanes: under ``-m "not slow"`` (``make test-fast``) a module marked slow as a whole
is not imported (tests/conftest.py); every other selection collects every module. Under
pytest-xdist (``make test``) the tests that share a fixture, and the Ray tests, are grouped."""

from __future__ import annotations

import pytest
from conftest import _deselects_slow, pytest_configure, pytest_ignore_collect, xdist_groups


class _Config:
    def __init__(self, markexpr: str) -> None:
        self.markexpr = markexpr

    def getoption(self, name: str, default: object = None) -> object:
        assert name == "markexpr"
        return self.markexpr


@pytest.mark.parametrize(
    ("expr", "deselects"),
    [
        ("not slow", True),
        ("not slow and not gpu", True),
        ("(not slow)", True),
        ("gpu and not slow", True),
        ("", False),
        ("slow", False),
        ("not slow or gpu", False),  # a slow test marked gpu is selected
        ("not gpu", False),
        ("not slowest", False),  # another marker's name
        ("not (", False),  # a bad expression: pytest reports it, every module is collected
    ],
)
def test_only_an_expression_that_drops_every_slow_test_skips_modules(expr, deselects):
    assert _deselects_slow(_Config(expr)) is deselects


@pytest.mark.parametrize(
    ("source", "ignored"),
    [
        ("import pytest\n\npytestmark = pytest.mark.slow\n\n\ndef test_x():\n    pass\n", True),
        ("import pytest\n\n\n@pytest.mark.slow\ndef test_x():\n    pass\n", False),
        ("import pytest\n\npytestmark = [pytest.mark.slow]\n", False),  # only the plain line
        ("# pytestmark = pytest.mark.slow\n", False),  # a comment is no marker
        ('"""pytestmark = pytest.mark.slow is how"""\n', False),
        ("pytestmark = pytest.mark.slowly\n", False),
    ],
)
def test_a_module_is_skipped_only_when_its_source_marks_it_slow(tmp_path, source, ignored):
    path = tmp_path / "test_mod.py"
    path.write_text(source)
    assert bool(pytest_ignore_collect(path, _Config("not slow"))) is ignored
    assert pytest_ignore_collect(path, _Config("")) is None  # make test: every module
    assert pytest_ignore_collect(path, _Config("slow")) is None
    other = tmp_path / "helpers.py"  # not a test module: never judged here
    other.write_text(source)
    assert pytest_ignore_collect(other, _Config("not slow")) is None


class _Def:
    def __init__(self, scope: str, baseid: str) -> None:
        self.scope, self.baseid = scope, baseid


class _Info:
    def __init__(self, defs: dict) -> None:
        self.names_closure = list(defs)
        self.name2fixturedefs = {name: [d] for name, d in defs.items()}


class _Item:
    def __init__(self, nodeid: str, ray: bool = False, **defs: _Def) -> None:
        self.nodeid, self._ray, self._fixtureinfo = nodeid, ray, _Info(defs)

    def get_closest_marker(self, name: str) -> object:
        return object() if name == "ray" and self._ray else None


def test_xdist_groups_join_the_users_of_a_shared_fixture_and_the_ray_tests():
    site = _Def("module", "tests/test_docs.py")
    run = _Def("module", "tests/test_t.py")
    other = _Def("session", "tests")
    items = [
        _Item("tests/test_a.py::plain", tmp_path=_Def("function", "tests")),
        _Item("tests/test_a.py::builtin", tmp_path_factory=_Def("session", "")),
        _Item("tests/test_t.py::one", run=run),
        _Item("tests/test_t.py::two", run=run, tmp_path=_Def("function", "")),
        _Item("tests/test_t.py::three", run=run, other=other),  # chains `other` in
        _Item("tests/test_u.py::uses_other", other=other),
        _Item("tests/test_docs.py::page", site=site),
        _Item("tests/test_docs.py::browser", site=site),
        _Item("tests/test_r.py::ray_alone", ray=True),
        _Item("tests/test_r.py::ray_with_site", ray=True, site=site),
    ]
    groups = xdist_groups(items)
    assert "tests/test_a.py::plain" not in groups and "tests/test_a.py::builtin" not in groups
    t = {groups[n] for n in groups if "test_t.py" in n or "test_u.py" in n}
    assert t == {"tests"}  # one group, named after the first place of definition
    assert len([n for n in groups if groups[n] == "tests"]) == 4
    ray = sorted(n for n, g in groups.items() if g == "ray")
    assert ray == [
        "tests/test_docs.py::browser",  # shares the site with a ray test: in the ray group
        "tests/test_docs.py::page",
        "tests/test_r.py::ray_alone",
        "tests/test_r.py::ray_with_site",
    ]
    assert xdist_groups(items[:2]) == {}


def test_a_plain_n_schedules_by_the_groups():
    class Option:
        dist = "load"  # what xdist sets for -n N

    config = type("Config", (), {"option": Option()})()
    pytest_configure(config)
    assert config.option.dist == "loadgroup"
    for other in ("no", "loadfile", "each"):
        config.option.dist = other
        pytest_configure(config)
        assert config.option.dist == other
