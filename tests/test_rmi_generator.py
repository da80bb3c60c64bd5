"""The RMI-like generator writes a loadable volume with both fluids, a perturbed interface and a
mixing layer, deterministically, one slice at a time."""
import numpy as np

import tilecast as tc
from tilecast.bench.rmi import MixingLayer, write_volume


def test_writes_a_loadable_two_fluid_volume(tmp_path):
    meta = write_volume((40, 36, 48), tmp_path, seed=3)
    vol = tc.load(meta)
    assert vol.shape == (40, 36, 48) and vol.dtype == np.uint8
    d = vol.data
    assert (d[0] < 80).mean() > 0.9 and (d[-1] > 160).mean() > 0.9        # light below, heavy above
    mid = d[20].astype(float)
    assert mid.std() > 10                                                 # the interface is not flat
    assert not list(tmp_path.glob(".*.tmp"))


def test_deterministic_and_slice_independent(tmp_path):
    a = MixingLayer((30, 20, 25), seed=1)
    b = MixingLayer((30, 20, 25), seed=1)
    c = MixingLayer((30, 20, 25), seed=2)
    assert np.array_equal(a.slice_uint8(13), b.slice_uint8(13))
    assert not np.array_equal(a.slice_uint8(13), c.slice_uint8(13))
    whole = np.stack([a.slice_uint8(z) for z in range(30)])
    write_volume((30, 20, 25), tmp_path, seed=1, name="v")
    assert np.array_equal(tc.load(tmp_path / "v.json").data, whole)
