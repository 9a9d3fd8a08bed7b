"""The run outputs (runners/monitor.py): the batched rows' cells are written byte for byte as
the number format (whole returns as ints, others by repr) one value at a time gives."""

import csv
import io
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from introspective_dqn.runners.monitor import _cells


def _fmt(x: float) -> str:
    """The rows' number format, one value at a time: a whole number as an int, else its repr."""
    x = float(x)
    if math.isfinite(x) and x == int(x) and abs(x) < 1e15:
        return str(int(x))
    return repr(x)

TRICKY = [0.0, -0.0, 1.0, -3.0, 200.0, 0.5, -2.25, 1e15 - 1, 1e15, -1e15, 1e16, 2.0**53, 0.1, 1 / 3,
          math.nan, math.inf, -math.inf, 5e-324, 123456789.0, 999.9999999999999]


def written(cells) -> str:
    buf = io.StringIO()
    csv.writer(buf).writerow(cells)
    return buf.getvalue()


def test_cells_write_as_fmt_on_tricky_values():
    assert written(_cells(TRICKY)) == written([_fmt(x) for x in TRICKY])
    assert written(_cells(np.array([3.0, 4.0]))) == "3,4\r\n"  # all whole: ints, no float left


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                          st.integers(-10**6, 10**6).map(float)), min_size=1, max_size=20))
def test_cells_write_as_fmt(values):
    assert written(_cells(values)) == written([_fmt(x) for x in values])
