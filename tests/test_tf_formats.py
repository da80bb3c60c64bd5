"""The transfer function JSON format (tilecast.tfspec): every kind parses to the table values its
definition gives in closed form at chosen bins, widgets blend as documented, colour maps are
matplotlib's, every malformed field is refused naming the file and the field, the discrimination
table stays exact for every TF kind (random widget sets against brute force), and the automatic TF
is deterministic and fog-free."""
import json
import os

import numpy as np
import pytest

import tilecast as tc
from tilecast.errors import TransferFunctionError
from tilecast.transfer import _check_range as check_range
from tilecast.transfer import DIFFUSE, SEMI_TRANSPARENT, TRANSPARENT, TransferFunction, auto_transfer_function

from test_discrimination import assert_classes_match_brute_force, brute_box_visibility, random_boxes
from test_io import NON_REGULAR, cli_error, within


# The 1-D table builders tilecast had before the JSON format moved to tfspec.py, kept here as the
# fixed reference that the old "points" / "gradient_ramp" files must still reproduce.

def piecewise_table(points, density_range, bins=256, name="tf"):
    """(bins, 1, 4) table from control points [[density, r, g, b, a], ...] sampled at bin centres."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 5 or len(pts) < 1:
        raise TransferFunctionError(f"{name}: 'points' must be a list of [density, r, g, b, a], got shape {pts.shape}")
    pts = pts[np.argsort(pts[:, 0], kind="stable")]
    lo, hi = check_range(f"{name}: density_range", density_range)
    centres = lo + (np.arange(int(bins)) + 0.5) * (hi - lo) / int(bins)
    table = np.stack([np.interp(centres, pts[:, 0], pts[:, c]) for c in range(1, 5)], axis=-1)
    return table[:, None, :]


def gradient_ramp(table, gradient_range, ramp, gbins=64, name="tf"):
    """Multiply the opacity of a 1-D table by a 0 -> 1 linear ramp over gradient magnitude [g0, g1]."""
    g0, g1 = check_range(f"{name}: gradient_ramp", ramp)
    lo, hi = check_range(f"{name}: gradient_range", gradient_range)
    centres = lo + (np.arange(int(gbins)) + 0.5) * (hi - lo) / int(gbins)
    w = np.clip((centres - g0) / (g1 - g0), 0.0, 1.0)
    out = np.repeat(table[:, :1, :], int(gbins), axis=1).copy()
    out[..., 3] *= w[None, :]
    return out

# Ranges and bins chosen so that bin centres fall on i + 0.5 (density) and j + 0.5 (gradient).
DR, GR, BINS = [0, 100], [0, 50], [100, 50]
DC = np.arange(100) + 0.5
GC = np.arange(50) + 0.5


def write(tmp_path, spec, name="tf.json"):
    path = tmp_path / name
    path.write_text(json.dumps(spec))
    return path


def load(tmp_path, spec, name="tf.json"):
    return TransferFunction.from_json(write(tmp_path, spec, name))


def widgets_spec(*widgets, blend=None, bins=BINS):
    spec = {"density_range": DR, "gradient_range": GR, "bins": bins, "widgets": list(widgets)}
    if blend:
        spec["blend"] = blend
    return spec


f32 = np.float32


# ------------------------------------------------------------------------------------- box widget

def test_box_is_exactly_its_opacity_inside_and_zero_outside(tmp_path):
    tf = load(tmp_path, widgets_spec({"type": "box", "density": [20, 40], "gradient": [10, 20],
                                      "opacity": 0.7, "color": [0.2, 0.4, 0.6]}))
    assert tf.shape == (100, 50) and tf.density_range == (0.0, 100.0) and tf.gradient_range == (0.0, 50.0)
    a = tf.table[..., 3]
    inside = np.zeros((100, 50), bool)
    inside[20:40, 10:20] = True                      # centres 20.5 .. 39.5 and 10.5 .. 19.5
    assert (a[inside] == f32(0.7)).all()
    assert (a[~inside] == 0).all()
    assert np.array_equal(tf.table[inside][:, :3], np.broadcast_to(np.array([0.2, 0.4, 0.6], f32), (inside.sum(), 3)))


def test_box_without_gradient_covers_every_gradient(tmp_path):
    tf = load(tmp_path, widgets_spec({"type": "box", "density": [0, 10.5], "opacity": 1.0}))
    a = tf.table[..., 3]
    assert (a[:11] == 1).all() and (a[11:] == 0).all()
    assert (tf.table[:11, :, :3] == 1).all()         # white when no colour is given


def test_box_soft_edges(tmp_path):
    tf = load(tmp_path, widgets_spec({"type": "box", "density": [20, 40], "gradient": [0, 50], "soft": [0.5, 0.0],
                                      "opacity": 0.8}))
    a = tf.table[:, 7, 3].astype(np.float64)
    # ramps over soft * half-width = 5 density units from each end
    want = np.where((DC >= 20) & (DC <= 40), 0.8 * np.clip(np.minimum(DC - 20, 40 - DC) / 5.0, 0, 1), 0.0)
    assert np.allclose(a, want, atol=1e-7)
    assert a[20] == pytest.approx(0.8 * 0.1) and a[25] == f32(0.8) and a[19] == 0
    assert (tf.table[20:40, :, 3] == tf.table[20:40, :1, 3]).all()   # no gradient softness asked


# ---------------------------------------------------------------------------------------- triangle

def test_triangle_values(tmp_path):
    tf = load(tmp_path, widgets_spec({"type": "triangle", "density": 50, "width": 40, "gradient_max": 40,
                                      "opacity": 0.6, "color": [1, 0.5, 0]}))
    a = tf.table[..., 3].astype(np.float64)
    D, G = DC[:, None], GC[None, :]
    hw = 20.0 * G / 40.0
    want = np.where((G <= 40) & (np.abs(D - 50) < hw), 0.6 * (1 - np.abs(D - 50) / hw), 0.0)
    assert np.allclose(a, want, atol=1e-7)
    # known points: at gradient 20.5 the half-width is 10.25
    assert a[50, 20] == pytest.approx(0.6 * (1 - 0.5 / 10.25), abs=1e-7)
    assert a[59, 20] == pytest.approx(0.6 * (1 - 9.5 / 10.25), abs=1e-7)
    assert a[61, 20] == 0 and a[50, 40] == 0          # outside the sides / above gradient_max
    assert a[50, 0] == 0                               # apex at gradient 0: half-width 0.25 at 0.5
    assert a[50, 1] == pytest.approx(0.6 * (1 - 0.5 / 0.75), abs=1e-7)
    assert (a[:, 40:] == 0).all()


def test_triangle_flat_and_gradient_min(tmp_path):
    tf = load(tmp_path, widgets_spec({"type": "triangle", "density": 50, "width": 40, "gradient_max": 40,
                                      "gradient_min": 10, "profile": "flat", "opacity": 0.5}))
    a = tf.table[..., 3]
    assert (a[:, :10] == 0).all()
    assert a[50, 20] == f32(0.5) and a[59, 20] == f32(0.5) and a[61, 20] == 0
    assert set(np.unique(a)) <= {f32(0), f32(0.5)}


# ---------------------------------------------------------------------------------------- gaussian

def test_gaussian_values_and_cutoff(tmp_path):
    tf = load(tmp_path, widgets_spec({"type": "gaussian", "center": [50, 20], "width": [10, 5], "opacity": 0.8}))
    a = tf.table[..., 3].astype(np.float64)
    r2 = ((DC[:, None] - 50) / 10) ** 2 + ((GC[None, :] - 20) / 5) ** 2
    want = np.where(r2 <= 9, 0.8 * np.exp(-0.5 * r2), 0.0)
    assert np.allclose(a, want, atol=1e-7)
    assert a[50, 20] == pytest.approx(0.8 * np.exp(-0.5 * (0.05 ** 2 + 0.1 ** 2)), abs=1e-7)
    assert a[79, 20] == pytest.approx(0.8 * np.exp(-0.5 * (2.95 ** 2 + 0.1 ** 2)), abs=1e-7)  # inside 3 widths
    assert a[80, 20] == 0 and a[50, 36] == 0                                          # beyond 3 widths
    tf2 = load(tmp_path, widgets_spec({"type": "gaussian", "center": [50, 20], "width": [10, 5], "opacity": 0.8,
                                       "cutoff": 1.0}), "tf2.json")
    assert tf2.table[61, 20, 3] == 0 and tf2.table[59, 20, 3] > 0


# ---------------------------------------------------------------------------------------- blending

RED = {"type": "box", "density": [10, 30], "opacity": 0.3, "color": [1, 0, 0]}
BLUE = {"type": "box", "density": [20, 40], "opacity": 0.5, "color": [0, 0, 1]}


@pytest.mark.parametrize("blend,both", [(None, 0.5), ("max", 0.5), ("sum", 0.8)])
def test_blend_opacity_and_opacity_weighted_colour(tmp_path, blend, both):
    tf = load(tmp_path, widgets_spec(RED, BLUE, blend=blend))
    t = tf.table
    assert (t[10:20, :, 3] == f32(0.3)).all() and (t[30:40, :, 3] == f32(0.5)).all()
    assert np.allclose(t[20:30, :, 3], both) and (t[40:, :, 3] == 0).all() and (t[:10, :, 3] == 0).all()
    assert np.allclose(t[20:30, :, :3], [0.3 / 0.8, 0, 0.5 / 0.8])           # weighted by opacity
    assert np.allclose(t[10:20, :, :3], [1, 0, 0]) and np.allclose(t[30:40, :, :3], [0, 0, 1])
    # order does not matter
    tf2 = load(tmp_path, widgets_spec(BLUE, RED, blend=blend), "tf2.json")
    assert np.allclose(tf2.table, t, atol=1e-7)


def test_sum_blend_clamps_at_one(tmp_path):
    a = dict(RED, opacity=0.7)
    b = dict(BLUE, opacity=0.6)
    t = load(tmp_path, widgets_spec(a, b, blend="sum")).table
    assert (t[20:30, :, 3] == 1).all() and (t[10:20, :, 3] == f32(0.7)).all()


# ----------------------------------------------------------------------------------------- colour

@pytest.mark.parametrize("name", ["viridis", "magma", "gray", "viridis_r", "coolwarm"])
def test_colormap_endpoints_equal_matplotlibs(tmp_path, name):
    import matplotlib
    cmap = matplotlib.colormaps[name]
    spec = {"density_range": DR, "gradient_range": GR, "bins": [100, 1], "opacity": [[0, 1], [100, 1]],
            "colormap": name, "colormap_range": [10, 90]}
    t = load(tmp_path, spec).table[:, 0, :3]
    lo, hi = np.asarray(cmap(0.0)[:3], f32), np.asarray(cmap(1.0)[:3], f32)
    assert (t[:10] == lo).all()          # centres <= 10 clamp to the low end
    assert (t[90:] == hi).all()          # centres >= 90 clamp to the high end
    assert np.array_equal(t[50], np.asarray(cmap((50.5 - 10) / 80)[:3], f32))
    # a widget's colormap, default range = the TF's density range
    w = load(tmp_path, widgets_spec({"type": "box", "density": [0, 100], "opacity": 1, "colormap": name}),
             "tf2.json").table
    assert np.array_equal(w[37, 5, :3], np.asarray(cmap(0.375)[:3], f32))


def test_colour_and_opacity_points(tmp_path):
    spec = {"density_range": DR, "gradient_range": GR, "color": [[0, 0, 0, 0], [100, 1, 0.5, 0.25]],
            "opacity": [[20, 0], [60, 0.8], [80, 0.8], [90, 0.1]], "bins": 100}
    tf = load(tmp_path, spec)
    assert tf.shape == (100, 1)                      # 1-D without a ramp: one gradient bin
    t = tf.table[:, 0].astype(np.float64)
    assert np.allclose(t[:, 0], DC / 100) and np.allclose(t[:, 1], DC / 200) and np.allclose(t[:, 2], DC / 400)
    assert np.allclose(t[:, 3], np.interp(DC, [20, 60, 80, 90], [0, 0.8, 0.8, 0.1]))
    assert (t[:20, 3] == 0).all() and np.allclose(t[90:, 3], 0.1)   # clamped beyond the end points


def test_opacity_points_with_gradient_ramp(tmp_path):
    spec = {"density_range": DR, "gradient_range": GR, "opacity": [[0, 1], [100, 1]], "color": [[0, 1, 1, 1]],
            "gradient_ramp": [10, 30], "bins": [100, 50]}
    t = load(tmp_path, spec).table
    assert t.shape == (100, 50, 4)
    assert np.allclose(t[3, :, 3], np.clip((GC - 10) / 20, 0, 1))


def test_points_are_the_older_format_unchanged(tmp_path):
    pts = [[0, 0, 0, 0, 0], [60, 1, 0.5, 0.2, 0.4], [255, 1, 1, 1, 1]]
    spec = {"density_range": [0, 255], "gradient_range": [0, 80], "points": pts}
    t = load(tmp_path, spec).table
    assert t.shape == (256, 1, 4)
    assert np.array_equal(t, piecewise_table(pts, [0, 255], 256).astype(f32))
    spec.update(gradient_ramp=[5, 25], gradient_bins=32, bins=128)
    t = load(tmp_path, spec, "tf2.json").table
    want = gradient_ramp(piecewise_table(pts, [0, 255], 128), [0, 80], [5, 25], 32)
    assert t.shape == (128, 32, 4) and np.array_equal(t, want.astype(f32))


def test_table_and_table_file(tmp_path):
    rng = np.random.default_rng(3)
    table = rng.random((7, 5, 4))
    t = load(tmp_path, {"density_range": [0, 1], "gradient_range": [0, 2], "table": table.tolist()}).table
    assert np.array_equal(t, table.astype(f32))
    (tmp_path / "sub").mkdir()
    np.save(tmp_path / "sub" / "t.npy", table.astype(f32))
    tf = load(tmp_path, {"density_range": [0, 1], "gradient_range": [0, 2], "table_file": "t.npy"}, "sub/tf.json")
    assert np.array_equal(tf.table, table.astype(f32))      # relative to the JSON's folder
    one_d = rng.random((9, 4))
    np.save(tmp_path / "sub" / "o.npy", one_d)
    tf = load(tmp_path, {"density_range": [0, 1], "gradient_range": [0, 2], "table_file": "o.npy"}, "sub/tf1.json")
    assert tf.shape == (9, 1)


def test_default_bins(tmp_path):
    base = {"density_range": DR, "gradient_range": GR}
    assert load(tmp_path, dict(base, widgets=[RED])).shape == (256, 64)
    assert load(tmp_path, dict(base, opacity=[[0, 1]])).shape == (256, 1)
    assert load(tmp_path, dict(base, opacity=[[0, 1]], gradient_ramp=[0, 5])).shape == (256, 64)
    assert load(tmp_path, dict(base, opacity=[[0, 1]], bins=[32, 8])).shape == (32, 8)
    assert load(tmp_path, dict(base, widgets=[RED], bins=[17, 3])).shape == (17, 3)


def test_from_spec_and_the_examples_folder():
    from pathlib import Path
    tf = TransferFunction.from_spec(widgets_spec(RED), name="mine")
    assert tf.name == "mine" and tf.table[15, 0, 3] == f32(0.3)
    examples = sorted((Path(__file__).resolve().parents[1] / "examples").glob("*.json"))
    assert len(examples) >= 5
    kinds = set()
    for path in examples:
        spec = json.loads(path.read_text())
        kinds |= {k for k in ("table_file", "points", "opacity", "widgets", "colormap") if k in spec}
        tf = TransferFunction.from_json(path)
        assert tf.table[..., 3].max() > 0, path
    assert kinds >= {"table_file", "points", "opacity", "widgets", "colormap"}


# ------------------------------------------------------------------------------------------ errors

BOX = {"type": "box", "density": [20, 40], "opacity": 0.5}
W = lambda **kw: widgets_spec(dict(BOX, **kw))            # noqa: E731

BAD = {
    "unknown_widget_type": (W(type="circle"), ["widgets[0].type", "circle", "box, triangle, gaussian"]),
    "widget_type_missing": (widgets_spec({"density": [1, 2], "opacity": 1}), ["widgets[0].type", "None"]),
    "opacity_string": (W(opacity="high"), ["widgets[0].opacity", "'high'"]),
    "opacity_bool": (W(opacity=True), ["widgets[0].opacity", "True"]),
    "opacity_above_1": (W(opacity=1.5), ["widgets[0].opacity", "1.5", "[0, 1]"]),
    "opacity_negative": (W(opacity=-0.1), ["widgets[0].opacity", "-0.1"]),
    "opacity_missing": (widgets_spec({"type": "box", "density": [1, 2]}), ["widgets[0]", "'opacity'"]),
    "colour_above_1": (W(color=[1.2, 0, 0]), ["widgets[0].color[0]", "1.2"]),
    "colour_length": (W(color=[1, 0]), ["widgets[0].color", "3 entries"]),
    "colour_and_colormap": (W(color=[1, 0, 0], colormap="viridis"), ["widgets[0]", "not both"]),
    "unknown_colormap": (W(colormap="virdis"), ["widgets[0].colormap", "virdis", "viridis"]),
    "colormap_not_string": (W(colormap=3), ["widgets[0].colormap", "3"]),
    "colormap_range_alone": (W(colormap_range=[0, 1]), ["widgets[0].colormap_range", "colormap"]),
    "box_reversed": (W(density=[40, 20]), ["widgets[0].density", "lo < hi"]),
    "box_density_string": (W(density="20-40"), ["widgets[0].density", "list"]),
    "box_gradient_nan": (W(gradient=[0, float("nan")]), ["widgets[0].gradient[1]", "nan"]),
    "box_soft_2": (W(soft=2), ["widgets[0].soft", "2", "[0, 1]"]),
    "widget_unknown_field": (W(opactiy=0.5), ["widgets[0]", "opactiy"]),
    "triangle_width_0": (widgets_spec({"type": "triangle", "density": 5, "width": 0, "opacity": 1}),
                         ["widgets[0].width", "> 0"]),
    "triangle_gmin": (widgets_spec({"type": "triangle", "density": 5, "width": 4, "gradient_max": 3,
                                    "gradient_min": 3, "opacity": 1}), ["widgets[0].gradient_min", "3"]),
    "triangle_profile": (widgets_spec({"type": "triangle", "density": 5, "width": 4, "opacity": 1,
                                       "profile": "round"}), ["widgets[0].profile", "round"]),
    "gaussian_width_negative": (widgets_spec({"type": "gaussian", "center": [1, 1], "width": [-1, 1],
                                              "opacity": 1}), ["widgets[0].width[0]", "-1"]),
    "gaussian_centre_length": (widgets_spec({"type": "gaussian", "center": [1], "width": [1, 1],
                                             "opacity": 1}), ["widgets[0].center", "2 entries"]),
    "second_widget": (widgets_spec(BOX, {"type": "gaussian", "center": [1, 1], "width": [1, 1], "opacity": 7}),
                      ["widgets[1].opacity", "7"]),
    "widget_not_object": (widgets_spec(BOX, 3), ["widgets[1]", "3"]),
    "widgets_empty": (widgets_spec(), ["widgets", "at least 1"]),
    "widgets_not_list": (dict(widgets_spec(), widgets={"type": "box"}), ["widgets", "list"]),
    "blend_unknown": (widgets_spec(BOX, blend="avg"), ["blend", "avg"]),
    "bins_zero": (widgets_spec(BOX, bins=[0, 5]), ["bins[0]", "0"]),
    "bins_string": (widgets_spec(BOX, bins="many"), ["bins", "many"]),
    "bins_length": (widgets_spec(BOX, bins=[10]), ["bins", "2 entries"]),
    "bins_huge": (widgets_spec(BOX, bins=[4096, 4096]), ["bins", "exceed"]),
    "bins_fraction": (widgets_spec(BOX, bins=[10.5, 2]), ["bins[0]", "10.5"]),
    "unknown_top_field": (dict(widgets_spec(BOX), colour=[1, 0, 0]), ["colour", "unknown field"]),
    "two_kinds": (dict(widgets_spec(BOX), points=[[0, 1, 1, 1, 1]]), ["only one kind", "points", "widgets"]),
    "no_kind": ({"density_range": DR, "gradient_range": GR}, ["needs one of"]),
    "ramp_with_widgets": (dict(widgets_spec(BOX), gradient_ramp=[0, 1]), ["gradient_ramp"]),
    "opacity_point_above_1": ({"density_range": DR, "gradient_range": GR, "opacity": [[0, 0], [50, 2]]},
                              ["opacity[1][1]", "2"]),
    "opacity_point_length": ({"density_range": DR, "gradient_range": GR, "opacity": [[0, 0, 1]]},
                             ["opacity[0]", "2 entries"]),
    "opacity_not_list": ({"density_range": DR, "gradient_range": GR, "opacity": 0.5}, ["opacity", "list"]),
    "colour_point_length": ({"density_range": DR, "gradient_range": GR, "opacity": [[0, 1]],
                             "color": [[0, 1, 1]]}, ["color[0]", "4 entries"]),
    "colour_point_density": ({"density_range": DR, "gradient_range": GR, "opacity": [[0, 1]],
                              "color": [["a", 1, 1, 1]]}, ["color[0][0]", "'a'"]),
    "colour_points_and_colormap": ({"density_range": DR, "gradient_range": GR, "opacity": [[0, 1]],
                                    "color": [[0, 1, 1, 1]], "colormap": "viridis"}, ["colormap", "not both"]),
    "color_without_opacity": ({"density_range": DR, "gradient_range": GR, "colormap": "viridis"}, ["'opacity'"]),
    "points_value": ({"density_range": DR, "gradient_range": GR, "points": [[0, 1, 1, 1, 1.5]]},
                     ["points[0][4]", "1.5"]),
    "ramp_reversed": ({"density_range": DR, "gradient_range": GR, "opacity": [[0, 1]], "gradient_ramp": [5, 1]},
                      ["gradient_ramp", "lo < hi"]),
    "table_strings": ({"density_range": DR, "gradient_range": GR, "table": [[["a", 0, 0, 0]]]}, ["table"]),
    "table_shape": ({"density_range": DR, "gradient_range": GR, "table": [[[0.1, 0.2, 0.3]]]}, ["shape"]),
    "table_range": ({"density_range": DR, "gradient_range": GR, "table": [[[0.1, 0.2, 0.3, 1.5]]]},
                    ["[0, 1]", "1.5"]),
    "table_file_missing": ({"density_range": DR, "gradient_range": GR, "table_file": "nope.npy"},
                           ["table_file", "nope.npy"]),
    "table_file_not_string": ({"density_range": DR, "gradient_range": GR, "table_file": 3}, ["table_file", "3"]),
    "range_missing": ({"gradient_range": GR, "widgets": [BOX]}, ["density_range"]),
    "range_reversed": ({"density_range": [5, 1], "gradient_range": GR, "widgets": [BOX]},
                       ["density_range", "lo < hi"]),
    "range_strings": ({"density_range": "0..1", "gradient_range": GR, "widgets": [BOX]}, ["density_range"]),
    "description_not_string": (dict(widgets_spec(BOX), description=3), ["description"]),
    "top_level_list": ([1, 2], ["JSON object"]),
    # JSON integers beyond float64 (a 400-digit number) are refused by name, not an OverflowError
    "range_bigint": ({"density_range": [0, 10 ** 400], "gradient_range": GR, "widgets": [BOX]},
                     ["density_range", "lo < hi", "1000000"]),
    "opacity_point_bigint": ({"density_range": DR, "gradient_range": GR, "opacity": [[10 ** 400, 0], [50, 1]]},
                             ["opacity[0][0]", "finite number", "1000000"]),
    "widget_opacity_bigint": (W(opacity=10 ** 400), ["widgets[0].opacity", "[0, 1]", "1000000"]),
    "gaussian_cutoff_bigint": (widgets_spec({"type": "gaussian", "center": [1, 1], "width": [1, 1], "opacity": 1,
                                             "cutoff": 10 ** 400}), ["widgets[0].cutoff", "1000000"]),
    # Ranges the kernels' float32 cannot hold or tell apart, and a ramp whose span overflows (it
    # divided by inf: a fully transparent image with exit 0)
    "range_beyond_float32": ({"density_range": [-1e308, 1e308], "gradient_range": GR, "widgets": [BOX]},
                             ["density_range", "float32", "1e+308"]),
    "range_below_float32": ({"density_range": [0, 1e-300], "gradient_range": GR, "widgets": [BOX]},
                            ["density_range", "float32", "1e-300"]),
    "gradient_range_negative": ({"density_range": DR, "gradient_range": [-10, -5], "widgets": [BOX]},
                                ["gradient_range", "never negative", "hi > 0"]),
    "gradient_ramp_overflow": ({"density_range": DR, "gradient_range": GR, "opacity": [[0, 0], [50, 1]],
                                "gradient_ramp": [-1e308, 1e308]}, ["gradient_ramp", "span", "1e+308"]),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_specification(tmp_path, case):
    spec, needles = BAD[case]
    path = tmp_path / "bad_tf.json"
    path.write_text(json.dumps(spec))            # json writes NaN as the literal NaN, which it reads back
    with pytest.raises(TransferFunctionError) as e:
        TransferFunction.from_json(path)
    msg = str(e.value)
    assert str(path) in msg, msg
    for needle in needles:
        assert needle in msg, (needle, msg)


@pytest.mark.parametrize("case", sorted(c for c in BAD if c.endswith("_bigint")))
def test_bad_specification_through_the_cli(tmp_path, capsys, case):
    spec, needles = BAD[case]
    path = write(tmp_path, spec)
    err = cli_error(["histogram", tmp_path / "v.json", "--tf", path, "-o", tmp_path / "h.png"], capsys)
    assert err.count("\n") == 1 and str(path) in err and all(n in err for n in needles), err


def test_bad_table_files(tmp_path):
    base = {"density_range": DR, "gradient_range": GR}
    np.save(tmp_path / "shape.npy", np.zeros((4, 4, 3)))
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    np.save(tmp_path / "big.npy", np.full((2, 2, 4), 3.0))
    (tmp_path / "junk.npy").write_bytes(b"not a numpy file")
    np.save(tmp_path / "bool.npy", np.ones((2, 2, 4), bool))
    for name, needle in [("shape.npy", "shape"), ("obj.npy", "obj.npy"), ("big.npy", "[0, 1]"), ("junk.npy", "junk.npy"),
                         ("bool.npy", "booleans")]:
        path = write(tmp_path, dict(base, table_file=name), f"tf_{name}.json")
        with pytest.raises(TransferFunctionError) as e:
            TransferFunction.from_json(path)
        assert str(path) in str(e.value) and needle in str(e.value) and "table_file" in str(e.value), str(e.value)


def test_boolean_table_entries_are_refused(tmp_path):
    """JSON true/false in a raw table would read as 1/0: refused, naming the entry."""
    table = [[[0.0, 0.0, 0.0, 0.0]], [[0.5, True, 0.5, 1.0]]]
    path = write(tmp_path, {"density_range": DR, "gradient_range": GR, "table": table}, "tf_bool.json")
    with pytest.raises(TransferFunctionError, match=r"tf_bool.json: table: .*entry \(1, 0, 1\) is True"):
        TransferFunction.from_json(path)


def test_unreadable_files(tmp_path):
    with pytest.raises(TransferFunctionError, match="missing.json: transfer function file not found"):
        TransferFunction.from_json(tmp_path / "missing.json")
    (tmp_path / "b.json").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(TransferFunctionError, match="b.json"):
        TransferFunction.from_json(tmp_path / "b.json")


@pytest.mark.parametrize("kind", sorted(NON_REGULAR))
def test_non_regular_tf_files_are_refused_not_opened(tmp_path, kind):
    make, needle = NON_REGULAR[kind]
    tf = make(tmp_path / "tf.json")
    with pytest.raises(TransferFunctionError, match=f"tf.json: transfer function file {needle}"):
        within(10, TransferFunction.from_json, tf, unblock=[tf])
    table = make(tmp_path / "table.npy")
    path = write(tmp_path, {"density_range": DR, "gradient_range": GR, "table_file": "table.npy"}, "t.json")
    with pytest.raises(TransferFunctionError) as e:
        within(10, TransferFunction.from_json, path, unblock=[table])
    assert f"{table}: table file {needle} (named by field 'table_file' in {path})" in str(e.value)


def test_fifo_tf_through_the_cli(tmp_path, capsys):
    tf = tmp_path / "tf.json"
    os.mkfifo(tf)
    err = cli_error(["histogram", tmp_path / "v.json", "--tf", tf, "-o", tmp_path / "h.png"], capsys,
                    seconds=10, unblock=[tf])                 # the TF is read before the volume
    assert "tf.json: transfer function file is a FIFO" in err


@pytest.mark.parametrize("text, needle", [
    ("[" * 100000, "nested too deeply"),
    ('{"density_range": [0, ' + "9" * 5000 + '], "gradient_range": [0, 1], "points": [[0, 1, 1, 1, 1]]}', "digits"),
])
def test_tf_json_the_parser_cannot_take(tmp_path, capsys, text, needle):
    (tmp_path / "tf.json").write_text(text)
    with pytest.raises(TransferFunctionError, match=f"tf.json: not valid JSON.*{needle}"):
        TransferFunction.from_json(tmp_path / "tf.json")
    err = cli_error(["histogram", tmp_path / "v.json", "--tf", tmp_path / "tf.json", "-o", tmp_path / "h.png"],
                    capsys)
    assert "tf.json" in err and needle in err


def test_table_file_claiming_a_huge_shape(tmp_path, monkeypatch):
    """Only the .npy header is read before the size checks: neither claim allocates anything."""
    with open(tmp_path / "huge.npy", "wb") as f:              # 100000 x 100000 x 4 doubles claimed, none there
        np.lib.format.write_array_header_1_0(f, {"descr": "<f8", "fortran_order": False,
                                                 "shape": (100000, 100000, 4)})
    path = write(tmp_path, {"density_range": DR, "gradient_range": GR, "table_file": "huge.npy"})
    with pytest.raises(TransferFunctionError, match="table_file: cannot load .*huge.npy"):
        TransferFunction.from_json(path)
    import tilecast.tfspec as tfspec
    monkeypatch.setattr(tfspec, "MAX_CELLS", 8)
    np.save(tmp_path / "big.npy", np.zeros((3, 3, 4)))
    path = write(tmp_path, {"density_range": DR, "gradient_range": GR, "table_file": "big.npy"})
    with pytest.raises(TransferFunctionError, match="table_file: .*big.npy holds 36 entries, more than 8 cells"):
        TransferFunction.from_json(path)


# ----------------------------------------------------- discrimination stays exact for every TF kind

def random_widget(rng, drange, grange):
    d0, d1 = drange
    g0, g1 = grange
    dw, gw = d1 - d0, g1 - g0
    kind = rng.choice(["box", "triangle", "gaussian"])
    colour = {"color": [float(v) for v in rng.random(3)]} if rng.random() < 0.7 else {"colormap": "magma"}
    opacity = float(rng.choice([1.0, 0.5, float(rng.random())]))
    if kind == "box":
        a, b = np.sort(rng.uniform(d0 - 0.1 * dw, d1 + 0.1 * dw, 2))
        w = {"type": "box", "density": [float(a), float(b) + 1e-3 * dw], "opacity": opacity}
        if rng.random() < 0.7:
            c, d = np.sort(rng.uniform(g0, g1, 2))
            w["gradient"] = [float(c), float(d) + 1e-3 * gw]
        if rng.random() < 0.5:
            w["soft"] = float(rng.random())
    elif kind == "triangle":
        w = {"type": "triangle", "density": float(rng.uniform(d0, d1)), "width": float(rng.uniform(0.05, 0.6) * dw),
             "gradient_max": float(rng.uniform(0.2, 1.1) * gw + g0), "opacity": opacity,
             "profile": str(rng.choice(["tent", "flat"]))}
        if rng.random() < 0.5:
            w["gradient_min"] = float(rng.uniform(0, 0.15) * gw)
    else:
        w = {"type": "gaussian", "center": [float(rng.uniform(d0, d1)), float(rng.uniform(g0, g1))],
             "width": [float(rng.uniform(0.02, 0.2) * dw), float(rng.uniform(0.05, 0.3) * gw)],
             "cutoff": float(rng.uniform(1, 3)), "opacity": opacity}
    w.update(colour)
    return w


@pytest.mark.parametrize("seed", range(8))
def test_discrimination_exact_for_random_widget_sets(seed):
    rng = np.random.default_rng(100 + seed)
    drange = [(0.0, 255.0), (-1000.0, 3000.0), (0.0, 1.0), (10.0, 20.0)][seed % 4]
    grange = [(0.0, 40.0), (0.0, 500.0), (0.0, 0.25), (2.0, 7.5)][seed % 4]
    nd, ng = int(rng.integers(4, 48)), int(rng.integers(1, 24))
    eps = 0.0 if seed % 3 else 0.2
    widgets = [random_widget(rng, drange, grange) for _ in range(int(rng.integers(1, 5)))]
    spec = {"density_range": list(drange), "gradient_range": list(grange), "bins": [nd, ng],
            "blend": str(rng.choice(["max", "sum"])), "widgets": widgets}
    tf = TransferFunction.from_spec(spec, name=f"random{seed}")
    alpha = tf.table[..., 3]
    D = tf.discrimination_table(eps)
    # D against its definition
    vis = (alpha > eps).astype(int)
    for i in range(nd):
        for j in range(ng):
            assert D[i + 1, j + 1] == vis[:i + 1, :j + 1].sum()
    boxes = random_boxes(rng, 600, drange, grange, nd, ng)
    got = tf.classify(boxes[:, 0], boxes[:, 1], boxes[:, 2], boxes[:, 3], epsilon=eps)
    assert_classes_match_brute_force(got, boxes, alpha, eps, drange, grange, nd, ng)


@pytest.mark.parametrize("kind", ["opacity", "points", "table"])
def test_discrimination_exact_for_1d_and_table_kinds(kind):
    rng = np.random.default_rng({"opacity": 1, "points": 2, "table": 3}[kind])
    drange, grange, nd, ng = (0.0, 100.0), (0.0, 10.0), 40, 6
    base = {"density_range": list(drange), "gradient_range": list(grange)}
    pts_d = np.sort(rng.uniform(-10, 110, 8))
    if kind == "opacity":
        a = np.where(rng.random(8) < 0.4, 0.0, rng.random(8))
        spec = dict(base, opacity=[[float(d), float(v)] for d, v in zip(pts_d, a)], colormap="viridis",
                    gradient_ramp=[2.0, 6.0], bins=[nd, ng])
    elif kind == "points":
        a = np.where(rng.random(8) < 0.4, 0.0, rng.random(8))
        spec = dict(base, points=[[float(d), 1, 0.5, 0.2, float(v)] for d, v in zip(pts_d, a)], bins=nd)
    else:
        t = rng.random((nd, ng, 4))
        t[rng.random((nd, ng)) < 0.5, 3] = 0
        spec = dict(base, table=t.tolist())
    tf = TransferFunction.from_spec(spec)
    alpha = tf.table[..., 3]
    boxes = random_boxes(rng, 400, drange, grange, *tf.shape)
    got = tf.classify(boxes[:, 0], boxes[:, 1], boxes[:, 2], boxes[:, 3])
    for box, c in zip(boxes, got):
        any_vis, all_vis = brute_box_visibility(alpha, 0.0, box, drange, grange)
        assert (c != TRANSPARENT) or not any_vis
        assert (c != DIFFUSE) or all_vis


# ------------------------------------------------------------------------------------- automatic TF

@pytest.fixture(scope="module")
def shells_index():
    from tilecast.procedural import nested_shells
    return tc.build_index(nested_shells(40), cache=False)


def test_auto_tf_is_deterministic_and_valid(shells_index):
    for method in ("boundary", "ramp"):
        a = auto_transfer_function(shells_index, method)
        b = auto_transfer_function(shells_index, method)
        assert np.array_equal(a.table, b.table) and a.density_range == b.density_range
        assert a.gradient_range == b.gradient_range and a.shape == (256, 64)
        assert a.table[..., 3].max() > 0 and 0 <= a.table.min() and a.table.max() <= 1
    d = tc.default_transfer_function(shells_index)
    assert np.array_equal(d.table, auto_transfer_function(shells_index, "boundary").table)
    with pytest.raises(TransferFunctionError, match="unknown automatic"):
        auto_transfer_function(shells_index, "magic")


def test_auto_tf_keeps_background_and_homogeneous_regions_clear(shells_index):
    tf = auto_transfer_function(shells_index, "boundary")
    bg = shells_index.background
    assert tf.lookup(bg, 0.0)[3] == 0                 # background with no gradient
    # low-gradient samples are never opaque: the first gradient bin is transparent at every density
    assert (tf.table[:, 0, 3] == 0).all()


def test_auto_tf_constant_volume_falls_back():
    vol = tc.Volume(np.full((6, 6, 6), 7, np.uint8), (1.0, 1.0, 1.0))
    tf = auto_transfer_function(tc.build_index(vol, cache=False), "boundary")
    assert np.isfinite(tf.table).all()


def test_auto_tf_on_real_data_has_no_fog():
    """tooth: the huge low-gradient peak near density 400 (the air around the tooth, noisy) and the
    dentin plateau near 850 stay transparent; the two boundary arches get opacity."""
    from pathlib import Path
    path = Path(__file__).resolve().parents[2] / "shared" / "data" / "tooth.json"
    if not path.exists():
        pytest.skip("no ../shared/data")
    tf = auto_transfer_function(tc.build_index(tc.load(path)), "boundary")
    assert tf.lookup(400, 10)[3] == 0 and tf.lookup(850, 10)[3] == 0
    assert tf.lookup(620, 150)[3] > 0.05 and tf.lookup(1000, 150)[3] > 0.1
