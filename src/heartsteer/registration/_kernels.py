"""numba kernels of registration, behind the checked functions of :mod:`.slicing`."""

from __future__ import annotations

import numpy as np
from numba import njit

_OPTS = dict(cache=True, nogil=True, boundscheck=False, error_model="numpy")


@njit(**_OPTS)
def chain_segments(nxt, prv):
    """Order directed segments into chains.

    Parameters
    ----------
    nxt, prv : int64 arrays of shape (s,)
        The segment that follows / precedes each one (-1 for none).

    Returns
    -------
    order : int64 array of shape (s,)
        Segment indices, chain after chain.
    start : int64 array of shape (c + 1,)
        ``order[start[i]:start[i+1]]`` is chain ``i``.
    closed : bool array of shape (c,)
    """
    s = nxt.shape[0]
    seen = np.zeros(s, np.bool_)
    order = np.empty(s, np.int64)
    start = np.empty(s + 1, np.int64)
    closed = np.zeros(s, np.bool_)
    k = 0
    c = 0
    # open chains first: they start at a segment without a predecessor
    for first in range(s):
        if prv[first] >= 0 or seen[first]:
            continue
        start[c] = k
        j = first
        while j >= 0 and not seen[j]:
            seen[j] = True
            order[k] = j
            k += 1
            j = nxt[j]
        c += 1
    # what is left lies on loops
    for first in range(s):
        if seen[first]:
            continue
        start[c] = k
        j = first
        while j >= 0 and not seen[j]:
            seen[j] = True
            order[k] = j
            k += 1
            j = nxt[j]
        closed[c] = j == first
        c += 1
    start[c] = k
    return order, start[: c + 1], closed[:c]
