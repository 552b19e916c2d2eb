"""Hypothesis strategies for random small MRFs and envelopes."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from seqpgm.mrf import BinaryMRF, LowerLinearEnvelope


def _values(draw: st.DrawFn, size: int, scale: float) -> np.ndarray:
    """Real values, sometimes small integers so that ties and degenerate lines occur."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    if draw(st.booleans()):
        return rng.integers(-3, 4, size=size).astype(float)
    return rng.normal(scale=scale, size=size)


@st.composite
def envelopes(draw: st.DrawFn, max_lines: int = 6) -> LowerLinearEnvelope:
    """Envelopes with 1-6 lines, slopes and intercepts of any sign."""
    k = draw(st.integers(1, max_lines))
    return LowerLinearEnvelope(_values(draw, k, 4.0), _values(draw, k, 2.0))


@st.composite
def mrfs(
    draw: st.DrawFn, max_nodes: int = 14, pairwise: bool = True, disjoint: bool | None = None
) -> BinaryMRF:
    """Random binary MRFs: overlapping (or disjoint) weighted cliques, pairwise weights ≥ 0."""
    n = draw(st.integers(1, max_nodes))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    unary = _values(draw, 2 * n, 2.0).reshape(n, 2)
    edges = weights = None
    if pairwise and n > 1 and draw(st.booleans()):
        m = draw(st.integers(1, 2 * n))
        edges = np.array([rng.choice(n, 2, replace=False) for _ in range(m)])
        weights = rng.uniform(0.0, 2.0, size=m)
    if disjoint is None:
        disjoint = draw(st.booleans())
    if disjoint:
        cuts = np.sort(
            rng.choice(np.arange(1, n + 1), size=min(n, draw(st.integers(1, 4))), replace=False)
        )
        order = rng.permutation(n)
        cliques = [order[start:stop] for start, stop in zip(np.r_[0, cuts[:-1]], cuts, strict=True)]
    else:
        cliques = [
            rng.choice(n, size=int(rng.integers(1, n + 1)), replace=False)
            for _ in range(draw(st.integers(0, 4)))
        ]
    if not cliques:
        return BinaryMRF(unary, edges, weights)
    clique_weights = None
    if draw(st.booleans()):
        clique_weights = [rng.uniform(0.0, 1.0, size=c.size) + 0.05 for c in cliques]
    return BinaryMRF(unary, edges, weights, cliques, clique_weights)
