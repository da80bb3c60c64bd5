"""Phase I dealt over several screen bands (threads), or over chunks of blocks of any size, gives exactly
the lists of a single band dealt in one chunk."""
import numpy as np
import pytest

import tilecast as tc
from tilecast.classification import Classification
from tilecast.phase1 import build_tile_lists
from tilecast.preprocess import build_index


def _scene(seed):
    """A noise block in a background margin, subcubes of 4, a TF showing its upper densities."""
    rng = np.random.default_rng(seed)
    data = np.zeros((30, 33, 28), np.uint8)
    data[4:26, 5:29, 3:25] = rng.integers(0, 255, (22, 24, 22), dtype=np.uint8)
    vol = tc.Volume(data)
    idx = build_index(vol, subcube=4, cache=False)
    table = np.zeros((64, 1, 4))
    table[20:, 0, 3] = np.linspace(0.01, 0.5, 44)
    cls = Classification(idx, tc.TransferFunction(table, (0, 255), (0, 1)))
    return cls, tc.Camera.paper_view(vol, 45, 102, "close", 45, 38)


@pytest.mark.parametrize("threads", [2, 3, 7])
@pytest.mark.parametrize("k", [1, 4, 70])
def test_bands_give_the_same_lists(threads, k):
    cls, cam = _scene(3)
    one = build_tile_lists(cls, cam, k, threads=1)
    many = build_tile_lists(cls, cam, k, threads=threads)
    assert one.entries.size > 0
    assert np.array_equal(one.offsets, many.offsets)
    assert np.array_equal(one.blocks[one.entries], many.blocks[many.entries])


@pytest.mark.parametrize("chunk", [1, 5])
@pytest.mark.parametrize("k", [1, 4, 70])
def test_chunks_give_the_same_lists(chunk, k):
    """Later chunks see the tiles that earlier ones filled (skip test, ranks after the earlier
    entries, weights summed over chunks)."""
    cls, cam = _scene(4)
    one = build_tile_lists(cls, cam, k, threads=1)
    assert cls.blocks["level"].size > 4 * chunk        # several chunks, each twice the last
    chunked = build_tile_lists(cls, cam, k, threads=2, chunk=chunk)
    assert one.entries.size > 0
    assert np.array_equal(one.offsets, chunked.offsets)
    assert np.array_equal(one.blocks[one.entries], chunked.blocks[chunked.entries])
    assert np.array_equal(one.tile_weights(), chunked.tile_weights())
    if k == 1:
        assert chunked.skipped_blocks > 0     # the skip test ran


@pytest.mark.parametrize("threads, chunk", [(8, 50), (5, 80), (3, 120)])
def test_bands_with_one_and_several_chunks(threads, chunk):
    """Some bands fit in one chunk while others need several: each band places its own entries.
    (These cases failed when only bands of several chunks computed ranks.)"""
    cls, cam = _scene(4)
    one = build_tile_lists(cls, cam, 70, threads=1)
    mixed = build_tile_lists(cls, cam, 70, threads=threads, chunk=chunk)
    assert one.entries.size > 0
    assert np.array_equal(one.offsets, mixed.offsets)
    assert np.array_equal(one.blocks[one.entries], mixed.blocks[mixed.entries])
    assert np.array_equal(one.tile_weights(), mixed.tile_weights())
