"""Fixtures shared by the test modules."""

import pickle

import pytest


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
