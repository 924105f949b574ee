"""surface.cells_near queries its grid in row chunks (bounded memory on long cracks): the chunking
must not change a single cell."""

import numpy as np
from hypothesis import given, settings, strategies as st

from damagemap.measure import surface


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 300), chunk=st.integers(1, 5_000),
       cell=st.floats(2e-4, 5e-3), reach_cells=st.floats(0.75, 6.0))
def test_chunked_query_equals_one_query(seed, n, chunk, cell, reach_cells):
    pts = np.cumsum(np.random.default_rng(seed).normal(size=(n, 2)) * 0.01, axis=0)
    kw = dict(cell=cell, reach=reach_cells * cell, max_cells=200_000)
    saved = surface.CELLS_PER_QUERY
    try:
        surface.CELLS_PER_QUERY = 10 ** 9
        whole = surface.cells_near(pts, **kw)
        surface.CELLS_PER_QUERY = chunk
        chunked = surface.cells_near(pts, **kw)
    finally:
        surface.CELLS_PER_QUERY = saved
    assert np.array_equal(whole[0], chunked[0]) and whole[1] == chunked[1] and whole[2] == chunked[2]
    assert np.array_equal(whole[3], chunked[3]) and np.array_equal(whole[4], chunked[4])
    assert len(whole[3]) >= 1  # a point's nearest cell centre is within 0.71 cells
