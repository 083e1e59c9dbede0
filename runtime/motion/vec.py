"""Small-vector helpers for the control tick (7-element joint vectors, 3-element TCP vectors).

On arrays this small the cost of a numpy call is its Python overhead, not its arithmetic: ``ndarray.any()`` /
``.all()`` go through numpy's Python-level reduction wrappers (about 0.6 us each on a 7-element mask), and
``np.count_nonzero`` through its array-function dispatch (about 0.25 us); reading the mask out as a list of Python
bools (``tolist``, one C call) and testing membership takes about 0.1 us. These helpers give ``mask.any()`` /
``mask.all()`` for boolean masks of any shape.
"""

from __future__ import annotations

import numpy as np


def any_true(mask: np.ndarray) -> bool:
    """``mask.any()`` for a boolean array (of any shape)."""
    return True in (mask.tolist() if mask.ndim == 1 else mask.ravel().tolist())


def all_true(mask: np.ndarray) -> bool:
    """``mask.all()`` for a boolean array (of any shape)."""
    return False not in (mask.tolist() if mask.ndim == 1 else mask.ravel().tolist())
