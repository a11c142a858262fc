"""Graph search on the guide's ground grid (numba): Dijkstra over the 8-connected cells, and the
flood fill that tells an enclosed start or goal (guide_search.py uses both)."""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _before(d1, i1, j1, d2, i2, j2):
    """Heap order (d, i, j): the order of Python's heapq on (d, (i, j)), so the path found is
    the one the earlier pure-Python search found, tie for tie."""
    if d1 != d2:
        return d1 < d2
    if i1 != i2:
        return i1 < i2
    return j1 < j2


@njit(cache=True, nogil=True)   # nogil: guides are built off the control thread
def dijkstra(factor, blocked, s0, s1, g0, g1, step):
    """Dijkstra on the 8-connected grid from (s0, s1), stopping at (g0, g1): (dist, prev); an
    edge costs step * its length * the mean of its cells' factors."""
    nx, ny = factor.shape
    dist = np.full((nx, ny), np.inf)
    prev = np.full((nx, ny, 2), -1, dtype=np.int64)
    cap = 1024
    hd, hi, hj = np.empty(cap), np.empty(cap, np.int64), np.empty(cap, np.int64)
    n = 1
    hd[0], hi[0], hj[0] = 0.0, s0, s1
    dist[s0, s1] = 0.0
    while n > 0:
        d, i, j = hd[0], hi[0], hj[0]
        n -= 1                      # pop: the last item sifts down from the root
        k = 0
        while True:
            c = 2 * k + 1
            if c >= n:
                break
            if c + 1 < n and _before(hd[c + 1], hi[c + 1], hj[c + 1], hd[c], hi[c], hj[c]):
                c += 1
            if not _before(hd[c], hi[c], hj[c], hd[n], hi[n], hj[n]):
                break
            hd[k], hi[k], hj[k] = hd[c], hi[c], hj[c]
            k = c
        hd[k], hi[k], hj[k] = hd[n], hi[n], hj[n]
        if i == g0 and j == g1:
            break
        if d > dist[i, j]:
            continue
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                if dx == 0 and dy == 0:
                    continue
                a, b = i + dx, j + dy
                if 0 <= a < nx and 0 <= b < ny and not blocked[a, b]:
                    length = math.hypot(float(dx), float(dy))
                    nd = d + step * length * 0.5 * (factor[i, j] + factor[a, b])
                    if nd < dist[a, b]:
                        dist[a, b] = nd
                        prev[a, b, 0], prev[a, b, 1] = i, j
                        if n == cap:        # push: grow the heap's arrays, then sift up
                            cap *= 2
                            hd2, hi2, hj2 = np.empty(cap), np.empty(cap, np.int64), np.empty(cap, np.int64)
                            hd2[:n], hi2[:n], hj2[:n] = hd[:n], hi[:n], hj[:n]
                            hd, hi, hj = hd2, hi2, hj2
                        k = n
                        n += 1
                        while k > 0:
                            p = (k - 1) // 2
                            if not _before(nd, a, b, hd[p], hi[p], hj[p]):
                                break
                            hd[k], hi[k], hj[k] = hd[p], hi[p], hj[p]
                            k = p
                        hd[k], hi[k], hj[k] = nd, a, b
    return dist, prev


@njit(cache=True, nogil=True)
def flood(blocked, i0, j0):
    """The cells reachable from (i0, j0) over unblocked 8-neighbours (a bool mask)."""
    nx, ny = blocked.shape
    seen = np.zeros((nx, ny), dtype=np.bool_)
    stack = np.empty((nx * ny, 2), dtype=np.int64)
    seen[i0, j0] = True
    stack[0, 0], stack[0, 1] = i0, j0
    n = 1
    while n > 0:
        n -= 1
        i, j = stack[n, 0], stack[n, 1]
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                a, b = i + dx, j + dy
                if 0 <= a < nx and 0 <= b < ny and not blocked[a, b] and not seen[a, b]:
                    seen[a, b] = True
                    stack[n, 0], stack[n, 1] = a, b
                    n += 1
    return seen
