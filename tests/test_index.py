"""Preprocessing (Wang & JaJa 3.1) against brute force: bricks, constant subcubes, subcube octrees,
the BONO tree, the histogram, slab-wise building and the on-disk cache. Every min/max is compared
exactly with a min/max recomputed from the raw voxels and an independently written gradient,
quantised to the index's documented uint16 steps."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import tilecast as tc
from tilecast.errors import RenderOptionError
from tilecast.preprocess import GRADIENT_STEPS, HIST_BINS, _build, build_index

SHAPE = (20, 23, 17)            # z, y, x
SPACING = (2.0, 1.0, 0.5)       # sz, sy, sx (exact binary fractions: gradients reproduce bit for bit)


def make_data(kind="uint8", seed=7):
    """Random voxels with background regions: a big zero box (interior subcubes are background),
    a thin zero slab touching non-zero voxels (density == bg, gradient != 0 on its faces), a constant
    non-background box (zero gradient, density != bg), and scattered background voxels."""
    rng = np.random.default_rng(seed)
    if kind == "uint8":
        bg = 0
        d = rng.integers(1, 256, SHAPE).astype(np.uint8)
    elif kind == "int16":
        bg = -100
        d = rng.integers(-3000, 3000, SHAPE).astype(np.int16)
        d[d == bg] = bg + 1
    elif kind == "float32":  # background 0.25, not the minimum
        bg = 0.25
        d = rng.normal(0.0, 2.0, SHAPE).astype(np.float32)
    elif kind == "constant":  # nothing but background: no bricks at all
        return np.zeros((6, 7, 5), np.uint8), 0
    elif kind == "tiny":      # a single subcube: 2 x 3 x 2 vertices
        return rng.integers(0, 4, (2, 3, 2)).astype(np.uint8), 0
    elif kind == "multiple":  # n - 1 a multiple of 4 and 8 on two axes, thin third axis
        d = rng.integers(0, 3, (9, 17, 2)).astype(np.uint16) * 1000
        d[:9, :9] = 0
        return d, 0
    d[:11, :13, :10] = bg                # >= one whole subcube + 1 vertex margin: background subcubes
    d[14:19, 0:9, 12:17] = bg            # background reaching the volume border
    d[3:4, 17:22, 8:15] = bg             # a slab: all-bg windows with non-zero gradient
    flat = rng.choice(d.size, 40, replace=False)
    d.reshape(-1)[flat] = bg
    d[9:18, 15:23, 0:6] = 77             # constant, not background: no brick either
    return d, bg


def brute_gradient(data, spacing):
    """|grad| per vertex: central differences inside, one-sided at the border, float32 arithmetic
    in the order np.gradient uses, so results are bit-identical to a correct implementation."""
    f = data.astype(np.float32)
    parts = []
    for axis, h in enumerate(spacing):
        h = np.float32(h)
        g = np.empty_like(f)
        n = f.shape[axis]

        def sl(a, b):
            s = [slice(None)] * 3
            s[axis] = slice(a, b)
            return tuple(s)
        g[sl(1, n - 1)] = (f[sl(2, n)] - f[sl(0, n - 2)]) / (np.float32(2.0) * h)
        g[sl(0, 1)] = (f[sl(1, 2)] - f[sl(0, 1)]) / h
        g[sl(n - 1, n)] = (f[sl(n - 1, n)] - f[sl(n - 2, n - 1)]) / h
        parts.append(g)
    gz, gy, gx = parts
    out = gx * gx + gy * gy
    out = out + gz * gz
    return np.sqrt(out)


def brute_gradient64(data, spacing):
    f = data.astype(np.float64)
    total = np.zeros(f.shape)
    for axis, h in enumerate(spacing):
        g = np.empty_like(f)
        m = np.moveaxis(f, axis, 0)
        gm = np.moveaxis(g, axis, 0)
        gm[1:-1] = (m[2:] - m[:-2]) / (2 * h)
        gm[0] = (m[1] - m[0]) / h
        gm[-1] = (m[-1] - m[-2]) / h
        total += g * g
    return np.sqrt(total)


def vrange(a, span, n):
    """Vertex indices a .. a+span clipped to the volume (edge replication = clipping for min/max)."""
    return min(a, n - 1), min(a + span, n - 1)


def window(arr, z, y, x):
    return arr[z[0]:z[1] + 1, y[0]:y[1] + 1, x[0]:x[1] + 1]


def minmax(dens, grad, z, y, x):
    d = window(dens, z, y, x)
    g = window(grad, z, y, x)
    return np.array([d.min(), d.max(), g.min(), g.max()], np.float32)


@pytest.fixture(scope="module", params=["uint8", "int16", "float32", "constant", "tiny", "multiple"])
def volume(request):
    data, bg = make_data(request.param)
    vol = tc.Volume(data, SPACING, background=bg)
    return vol, data, bg, request.param in ("uint8", "int16", "float32")


@pytest.fixture(scope="module", params=[4, 8])
def built(request, volume):
    vol, data, bg, main = volume
    B = request.param
    idx = build_index(vol, subcube=B, cache=False)
    steps, grad = quantised(brute_gradient(data, SPACING), idx)
    return idx, vol, data, bg, grad, B, main, steps   # main: one of the volumes built to exercise every case


def gradient_unit(data, spacing):
    """The documented step: the largest possible difference quotient over 65535 steps."""
    span = float(data.max()) - float(data.min())
    bound = span * np.sqrt(sum(1.0 / s ** 2 for s in spacing))
    return np.float32(bound / 65535) if bound > 0 else np.float32(1.0)


def quantised(grad, idx):
    unit = np.float32(idx.gradient_unit)
    steps = np.minimum(np.rint(grad / unit), GRADIENT_STEPS).astype(np.uint16)
    return steps, steps.astype(np.float32) * unit


def test_gradient_matches_independent_differences(built):
    idx, vol, data, bg, grad, B, main, steps = built
    exact = brute_gradient(data, SPACING)
    g64 = brute_gradient64(data, SPACING)
    np.testing.assert_allclose(exact, g64, rtol=1e-5, atol=1e-3)
    unit = gradient_unit(data, SPACING)
    assert np.float32(idx.gradient_unit) == unit
    assert (exact <= np.float32(GRADIENT_STEPS) * unit * (1 + 1e-6)).all()   # the bound holds
    # half a step, plus the float32 rounding of step * unit
    assert (np.abs(grad.astype(np.float64) - exact) <= 0.5 * unit + 2.5e-7 * exact).all()


def test_grid_and_bricks(built):
    idx, vol, data, bg, grad, B, main, steps = built
    nz, ny, nx = data.shape
    G = tuple(-(-(n - 1) // B) for n in data.shape)
    assert idx.grid == G
    assert idx.subcube == B
    assert idx.brick_density.dtype == data.dtype
    assert idx.brick_density.shape == (idx.n_bricks, B + 1, B + 1, B + 1)
    assert idx.brick_gradient.shape == idx.brick_density.shape
    # brick_of / brick_subcube are inverse maps
    nb = idx.n_bricks
    assert sorted(idx.brick_subcube.tolist()) == idx.brick_subcube.tolist()
    assert len(set(idx.brick_subcube.tolist())) == nb
    assert np.array_equal(idx.brick_of.reshape(-1)[idx.brick_subcube], np.arange(nb))
    assert (idx.brick_of >= 0).sum() == nb
    assert idx.brick_of.min() >= -1
    n_windows_constant_with_gradient = 0
    n_constant = n_constant_not_bg = 0
    for sz in range(G[0]):
        for sy in range(G[1]):
            for sx in range(G[2]):
                # (B+1)^3 vertex window, edge-replicated beyond the volume
                iz = np.minimum(sz * B + np.arange(B + 1), nz - 1)
                iy = np.minimum(sy * B + np.arange(B + 1), ny - 1)
                ix = np.minimum(sx * B + np.arange(B + 1), nx - 1)
                wd = data[np.ix_(iz, iy, ix)]
                wq = steps[np.ix_(iz, iy, ix)]
                all_same = bool((wd == wd.flat[0]).all())
                is_const = all_same and bool((wq == 0).all())
                n_constant += is_const
                n_constant_not_bg += is_const and wd.flat[0] != data.dtype.type(bg)
                n_windows_constant_with_gradient += all_same and not is_const
                lin = (sz * G[1] + sy) * G[2] + sx
                b = idx.brick_of[sz, sy, sx]
                if is_const:
                    assert b == -1, (sz, sy, sx)
                    continue
                assert b >= 0, (sz, sy, sx)
                assert idx.brick_subcube[b] == lin
                assert np.array_equal(idx.brick_density[b], wd), (sz, sy, sx)
                assert idx.brick_gradient.dtype == np.uint16
                assert np.array_equal(idx.brick_gradient[b], wq), (sz, sy, sx)
    if main:                                  # the cases are exercised
        assert n_constant > 0
        if B == 4:
            assert n_windows_constant_with_gradient > 0 and n_constant_not_bg > 0


def test_subcube_octrees(built):
    idx, vol, data, bg, grad, B, main, steps = built
    nz, ny, nx = data.shape
    G = idx.grid
    levels = int(np.log2(B))                     # depth 0 (whole subcube) .. leaves of 2 cells
    assert len(idx.octree) == levels
    assert idx.leaves_per_subcube == (B // 2) ** 3
    for j in range(levels):
        h = 1 << j
        span = B // h
        assert idx.octree[j].shape == (idx.n_bricks, h ** 3, 4)
        for b, lin in enumerate(idx.brick_subcube):
            sz, sy, sx = np.unravel_index(lin, G)
            for lz in range(h):
                for ly in range(h):
                    for lx in range(h):
                        z = vrange(sz * B + lz * span, span, nz)
                        y = vrange(sy * B + ly * span, span, ny)
                        x = vrange(sx * B + lx * span, span, nx)
                        want = minmax(data, grad, z, y, x)
                        got = idx.octree[j][b, (lz * h + ly) * h + lx]
                        assert np.array_equal(got, want), (j, b, lz, ly, lx, got, want)


def test_bono_tree(built):
    idx, vol, data, bg, grad, B, main, steps = built
    nz, ny, nx = data.shape
    G = idx.grid
    depth = int(np.ceil(np.log2(max(G)))) if max(G) > 1 else 0
    assert idx.depth == depth
    assert len(idx.bono_levels) == depth + 1
    nmax = np.array([nx - 1, ny - 1, nz - 1])
    for l in range(depth + 1):
        f = 1 << (depth - l)
        want_shape = tuple(-(-g // f) for g in G)
        lvl = idx.bono_levels[l]
        assert lvl.shape == want_shape + (4,), (l, lvl.shape)
        coords = np.argwhere(np.ones(want_shape, bool))
        lo, hi = idx.box_of_level(l, coords)
        span = f * B
        assert np.array_equal(lo, coords[:, ::-1] * span)
        assert np.array_equal(hi, np.minimum(coords[:, ::-1] * span + span, nmax))
        for c, a, b in zip(coords, lo, hi):
            want = minmax(data, grad, (a[2], b[2]), (a[1], b[1]), (a[0], b[0]))
            assert np.array_equal(lvl[tuple(c)], want), (l, c, lvl[tuple(c)], want)
    # constant subcubes enter the tree as (value, value, 0, 0): the kernel samples them from there
    leaf = idx.bono_levels[-1]
    const = idx.brick_of < 0
    assert const.any() or not main
    assert (leaf[const][:, 0] == leaf[const][:, 1]).all() and (leaf[const][:, 2:] == 0).all()
    # and the others agree with their octree root
    root = idx.octree[0][:, 0]
    assert np.array_equal(leaf.reshape(-1, 4)[idx.brick_subcube], root)


def test_histogram(built):
    idx, vol, data, bg, grad, B, main, steps = built
    assert idx.histogram.shape == HIST_BINS
    assert (idx.histogram >= 0).all()
    assert int(idx.histogram.sum()) == data.size
    assert idx.gradient_max == pytest.approx(float(grad.max()), rel=0, abs=0)
    vmin, vmax = float(data.min()), float(data.max())
    if vmax > vmin:
        assert idx.hist_density_range == (vmin, vmax)
    else:                                        # a constant volume gets a unit-wide range around it
        assert idx.hist_density_range == (vmin - 0.5, vmax + 0.5)
    assert idx.hist_gradient_range == (0.0, float(grad.max()) if grad.max() > 0 else 1.0)
    if data.dtype == np.uint8 and vmax > vmin:  # integer values never sit on a bin edge except the ends
        bins = np.minimum(np.floor((data.astype(np.float64) - vmin) / (vmax - vmin) * HIST_BINS[0]),
                          HIST_BINS[0] - 1).astype(int)
        assert np.array_equal(idx.histogram.sum(axis=1), np.bincount(bins.ravel(), minlength=HIST_BINS[0]))
    want, _, _ = np.histogram2d(data.reshape(-1).astype(np.float32), grad.reshape(-1), bins=HIST_BINS,
                                range=[list(idx.hist_density_range), list(idx.hist_gradient_range)])
    assert np.array_equal(idx.histogram, want.astype(np.int64))


@pytest.mark.parametrize("B", [4, 8])
@pytest.mark.parametrize("kind", ["uint8", "int16", "float32", "multiple"])
def test_slabs_give_the_whole_volume_index(tmp_path, kind, B):
    """One subcube layer per slab (the out-of-core path), from a memory-mapped file, builds exactly
    the index of one slab over the in-memory volume."""
    data, bg = make_data(kind)
    path = tmp_path / "v.npy"
    np.save(path, data)
    mapped = np.load(path, mmap_mode="r")
    whole = _build(tc.Volume(data, SPACING, background=bg), B)
    layered = _build(tc.Volume(mapped, SPACING, background=bg), B, slab_budget=1)
    assert isinstance(tc.Volume(mapped, SPACING).data, np.memmap)
    assert_same_index(whole, layered)


def test_bad_subcube_size():
    data, bg = make_data()
    vol = tc.Volume(data, SPACING)
    for bad in (3, 2, 16, 0, -4):
        with pytest.raises(RenderOptionError):
            build_index(vol, subcube=bad, cache=False)
    with pytest.raises(RenderOptionError):
        build_index(vol, subcube=3, cache=True)


# ---------------------------------------------------------------------------------------------- cache

def _arrays(idx):
    out = {name: getattr(idx, name) for name in ("brick_of", "brick_subcube", "brick_density",
                                                 "brick_gradient", "histogram")}
    out.update({f"bono_{i}": a for i, a in enumerate(idx.bono_levels)})
    out.update({f"octree_d_{j}": a for j, a in enumerate(idx.octree_density)})
    out.update({f"octree_g_{j}": a for j, a in enumerate(idx.octree_gradient)})
    return out


def assert_same_index(a, b):
    aa, bb = _arrays(a), _arrays(b)
    assert aa.keys() == bb.keys()
    for name in aa:
        assert aa[name].dtype == bb[name].dtype, name
        assert np.array_equal(aa[name], bb[name]), name
    for name in ("subcube", "shape", "spacing", "background", "dtype", "data_nbytes", "gradient_max",
                 "gradient_unit", "value_range", "hist_density_range", "hist_gradient_range"):
        va, vb = getattr(a, name), getattr(b, name)
        assert (tuple(va) if isinstance(va, (list, tuple)) else va) == \
               (tuple(vb) if isinstance(vb, (list, tuple)) else vb), name
    assert a.grid == b.grid and a.depth == b.depth


@pytest.fixture(scope="module")
def cache_volume():
    data, bg = make_data("uint8", seed=11)
    return tc.Volume(data, SPACING), data


def only_file(folder):
    files = list(Path(folder).glob("*.npz"))
    assert len(files) == 1, files
    return files[0]


@pytest.mark.parametrize("B", [4, 8])
def test_cache_round_trip(tmp_path, cache_volume, B):
    vol, _ = cache_volume
    ref = build_index(vol, subcube=B, cache=False)
    first = build_index(vol, subcube=B, cache=True, cache_dir=tmp_path)
    assert first.from_cache is False
    second = build_index(vol, subcube=B, cache=True, cache_dir=tmp_path)
    assert second.from_cache is True
    assert_same_index(second, first)
    assert_same_index(second, ref)
    # the other subcube size is a different cache entry
    other = build_index(vol, subcube=12 - B, cache=True, cache_dir=tmp_path)
    assert other.from_cache is False and other.subcube == 12 - B


@pytest.mark.parametrize("keep", [0, 100, 0.5, -30])
def test_cache_truncated_file_is_rebuilt(tmp_path, cache_volume, keep):
    vol, _ = cache_volume
    ref = build_index(vol, subcube=4, cache=False)
    build_index(vol, subcube=4, cache=True, cache_dir=tmp_path)
    path = only_file(tmp_path)
    raw = path.read_bytes()
    n = int(len(raw) * keep) if isinstance(keep, float) else (keep if keep >= 0 else len(raw) + keep)
    path.write_bytes(raw[:n])
    again = build_index(vol, subcube=4, cache=True, cache_dir=tmp_path)
    assert again.from_cache is False
    assert_same_index(again, ref)
    healed = build_index(vol, subcube=4, cache=True, cache_dir=tmp_path)   # the rebuild was saved
    assert healed.from_cache is True
    assert_same_index(healed, ref)


def test_cache_from_other_data_under_same_name_is_rebuilt(tmp_path, cache_volume):
    vol, data = cache_volume
    changed = data.copy()
    z, y, x = 15, 4, 3
    changed[z, y, x] = np.uint8(changed[z, y, x] ^ 0x55 or 9)
    vol2 = tc.Volume(changed, SPACING)
    d1, d2 = tmp_path / "a", tmp_path / "b"
    build_index(vol, subcube=4, cache=True, cache_dir=d1)
    ref2 = build_index(vol2, subcube=4, cache=True, cache_dir=d2)
    f1, f2 = only_file(d1), only_file(d2)
    assert f1.name != f2.name
    shutil.copyfile(f1, f2)                                  # vol's index under vol2's name
    got = build_index(vol2, subcube=4, cache=True, cache_dir=d2)
    assert got.from_cache is False
    assert_same_index(got, ref2)
    assert_same_index(got, build_index(vol2, subcube=4, cache=False))
    # the changed voxel shows in the brick data (so the test could tell the two indexes apart)
    ref1 = build_index(vol, subcube=4, cache=False)
    assert not all(np.array_equal(a, b) for a, b in zip(_arrays(ref1).values(), _arrays(got).values())
                   if a.shape == b.shape)


def _rewrite_meta(path, meta_bytes):
    with np.load(path) as z:
        arrays = {name: z[name] for name in z.files}
    arrays["meta"] = np.frombuffer(meta_bytes, dtype=np.uint8)
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def _meta(path):
    with np.load(path) as z:
        return json.loads(bytes(z["meta"]).decode())


@pytest.mark.parametrize("how", ["garbage", "truncated_json", "wrong_key", "empty"])
def test_cache_corrupted_meta_is_rebuilt(tmp_path, cache_volume, how):
    vol, _ = cache_volume
    ref = build_index(vol, subcube=4, cache=False)
    build_index(vol, subcube=4, cache=True, cache_dir=tmp_path)
    path = only_file(tmp_path)
    meta_text = json.dumps(_meta(path)).encode()
    if how == "garbage":
        blob = bytes(np.random.default_rng(3).integers(0, 256, 200, dtype=np.uint8))
    elif how == "truncated_json":
        blob = meta_text[: len(meta_text) // 2]
    elif how == "wrong_key":
        m = _meta(path)
        m["key"] = m["key"].replace('"subcube": 4', '"subcube": 8')
        assert m["key"] != _meta(path)["key"]
        blob = json.dumps(m).encode()
    else:
        blob = b""
    _rewrite_meta(path, blob)
    again = build_index(vol, subcube=4, cache=True, cache_dir=tmp_path)
    assert again.from_cache is False
    assert_same_index(again, ref)
    assert build_index(vol, subcube=4, cache=True, cache_dir=tmp_path).from_cache is True


@pytest.mark.parametrize("how", ["not_an_object", "field_missing", "subcube_missing"])
def test_cache_structurally_bad_meta_is_rebuilt(tmp_path, cache_volume, how):
    """Meta that parses as JSON but is not what save() writes (a list; the right key but a field
    gone) must count as a corrupt cache too, not crash build_index."""
    vol, _ = cache_volume
    ref = build_index(vol, subcube=4, cache=False)
    build_index(vol, subcube=4, cache=True, cache_dir=tmp_path)
    path = only_file(tmp_path)
    m = _meta(path)
    if how == "not_an_object":
        blob = json.dumps([m["key"]]).encode()
    else:
        del m["shape" if how == "field_missing" else "subcube"]
        blob = json.dumps(m).encode()
    _rewrite_meta(path, blob)
    again = build_index(vol, subcube=4, cache=True, cache_dir=tmp_path)
    assert again.from_cache is False
    assert_same_index(again, ref)


def test_cache_missing_array_is_rebuilt(tmp_path, cache_volume):
    vol, _ = cache_volume
    ref = build_index(vol, subcube=4, cache=False)
    build_index(vol, subcube=4, cache=True, cache_dir=tmp_path)
    path = only_file(tmp_path)
    with np.load(path) as z:
        arrays = {name: z[name] for name in z.files if name != "brick_gradient"}
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    again = build_index(vol, subcube=4, cache=True, cache_dir=tmp_path)
    assert again.from_cache is False
    assert_same_index(again, ref)
