"""benchmarks/ab_trees.py's case names: what each one measures, and the names it refuses."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "ab_trees.py"


def _module():
    spec = importlib.util.spec_from_file_location("ab_trees", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize(
    "case, expected",
    [
        ("b1", ("batched", 1, 1)),
        ("b4096", ("batched", 4096, 1)),
        ("b256x2", ("batched", 256, 2)),
        ("b4096x2", ("batched", 4096, 2)),
        ("parallel", ("parallel", 1, 1)),
        ("vec", ("vec", 16, 1)),
    ],
)
def test_cases_name_what_they_measure(case, expected):
    assert _module().parse_case(case) == expected


@pytest.mark.parametrize(
    "case", ["", "b", "b0", "b-1", "bx2", "b256x0", "b256x", "b256x2x2", "B256", " b1", "b1.5",
             "vecx2", "parallel2", "b２５６", "../b1"],
)  # fmt: skip
def test_case_names_that_mean_nothing_are_refused(case):
    with pytest.raises(ValueError, match="unknown case"):
        _module().parse_case(case)


def test_every_listed_case_parses_and_the_threaded_ones_force_the_parallel_builds():
    ab = _module()
    for case in ab.CASES:
        ab.parse_case(case)
    assert {c for c in ab.CASES if ab.parse_case(c)[2] > 1} == {"b256x2", "b4096x2"}


def test_the_cli_refuses_a_bad_case_in_one_line_with_status_2(tmp_path):
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), str(tmp_path), str(tmp_path), "--cases", "b1,b0"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "unknown case 'b0'" in proc.stderr and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("ab_trees.py: error: ")
