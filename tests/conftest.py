"""Fixtures shared by the test modules."""

import builtins
import pickle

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
