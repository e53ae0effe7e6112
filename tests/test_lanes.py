"""The test lanes: under ``-m "not slow"`` (``make test-fast``) a module marked slow as a whole
is not imported (tests/conftest.py); every other selection collects every module."""

from __future__ import annotations

import pytest
from conftest import _deselects_slow, pytest_ignore_collect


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
