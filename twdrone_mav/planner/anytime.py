"""Anytime planning (Planner.plan with a deadline): the sample blocks scored a chunk at a time in
the planner's block order until the deadline, predicted from the measured cost per block. A part
of Planner (a mixin over its block order, its bounds min_blocks and max_blocks, and block_s)."""
from __future__ import annotations

import time

import numpy as np

from .kernels import ANYTIME_CHUNK, LANES, score_samples

BLOCK_COST_GAIN = 0.1   # how fast the measured cost per block follows a faster machine state


class AnytimeScoring:
    """Planner's methods that score part of the samples and say which ones."""

    def _score_until(self, args, deadline) -> int:
        """Anytime scoring: ANYTIME_CHUNK blocks at a time in block_order, at least min_blocks,
        at most max_blocks, and a chunk only when it is predicted to end before the deadline
        (from the cost per block measured so far: a chunk started just before the deadline would
        end after it)."""
        n_blocks, n_total = 0, max(self.min_blocks, min(self.max_blocks, len(self.block_order)))
        while n_blocks < n_total:
            chunk = self.block_order[n_blocks:min(n_blocks + ANYTIME_CHUNK, n_total)]
            t = time.perf_counter()
            if n_blocks >= self.min_blocks and t + self.block_s * len(chunk) > deadline:
                break
            score_samples(*args, chunk, self.ft)
            per_block = (time.perf_counter() - t) / len(chunk)
            # a slow chunk (a preemption) counts at once, a fast one slowly: a budget errs late
            self.block_s = per_block if per_block > self.block_s else \
                self.block_s + BLOCK_COST_GAIN * (per_block - self.block_s)
            n_blocks += len(chunk)
        return n_blocks

    def _used_samples(self, n_blocks):
        """Indices (ascending) of the samples of the first n_blocks blocks, or None for all."""
        if n_blocks >= len(self.block_order):
            return None
        blocks = np.sort(self.block_order[:n_blocks])
        idx = (blocks[:, None] * LANES + np.arange(LANES)[None, :]).ravel()
        return idx[idx < self.K]
