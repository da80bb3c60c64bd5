"""Phase I dealt over several screen bands (threads) gives exactly the lists of a single band."""
import numpy as np
import pytest

import tilecast as tc
from tilecast.classification import Classification
from tilecast.phase1 import build_tile_lists
from tilecast.preprocess import build_index


@pytest.mark.parametrize("threads", [2, 3, 7])
@pytest.mark.parametrize("k", [1, 4, 70])
def test_bands_give_the_same_lists(threads, k):
    rng = np.random.default_rng(3)
    data = np.zeros((30, 33, 28), np.uint8)
    data[4:26, 5:29, 3:25] = rng.integers(0, 255, (22, 24, 22), dtype=np.uint8)
    vol = tc.Volume(data)
    idx = build_index(vol, subcube=4, cache=False)
    table = np.zeros((64, 1, 4))
    table[20:, 0, 3] = np.linspace(0.01, 0.5, 44)
    cls = Classification(idx, tc.TransferFunction(table, (0, 255), (0, 1)))
    cam = tc.Camera.paper_view(vol, 45, 102, "close", 45, 38)
    one = build_tile_lists(cls, cam, k, threads=1)
    many = build_tile_lists(cls, cam, k, threads=threads)
    assert one.entries.size > 0
    assert np.array_equal(one.offsets, many.offsets)
    assert np.array_equal(one.blocks[one.entries], many.blocks[many.entries])
