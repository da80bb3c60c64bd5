"""Renderer and Frame: the two phases of Wang & JaJa put together for one volume."""
from __future__ import annotations

import copy
import time

import numpy as np

from . import clrt
from .camera import Camera
from .classification import classify
from .clip import Region
from .errors import RenderOptionError, TilecastError
from .frame import Frame
from .layouts import COUNTER_FIELDS, FRAME_DTYPE, GROUP_COUNTER_FIELDS, N_COUNTERS, RENDER_KERNEL_ARGS
from .options import (DEFAULT_SUBCUBE, DEFAULT_TILE, LANE_CHOICES, MAX_K,
                      MAX_SAMPLE_INDEX, TILE_SIZES)
from .phase1 import build_tile_lists, choose_block_levels
from .modes import rendering_mode
from .preprocess import build_index
from .tasks import geometric_tasks, zorder_tiles
from .transfer import TransferFunction

FINE = 8                                   # fine (task) tile side in pixels = one work-group
_C_TYPES = {"uint8": "uchar", "uint16": "ushort", "int16": "short", "float32": "float"}


def available_memory_bytes():
    """MemAvailable from /proc/meminfo (what can be had without swapping); None where unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


# Peak memory per pixel of a frame, measured as the growth of the process's peak RSS from 1024² to
# 3072² (`/usr/bin/time -f %M tilecast render`, a 16³ volume): 40 bytes rendering to .npy (the float
# RGBA image on the device and on the host, Phase I's per-tile arrays), 49 more writing a PNG (the
# composited and quantised copies). Rounded up.
FRAME_BYTES_PER_PIXEL = 48
PNG_BYTES_PER_PIXEL = 56


def frame_memory_bytes(width, height, k):
    """Host + device bytes a frame needs: FRAME_BYTES_PER_PIXEL, and list entries at an eighth of
    the worst case k per 2x2 tile."""
    tiles = -(-width // 2) * -(-height // 2)
    return width * height * FRAME_BYTES_PER_PIXEL + tiles * max(k, 1) * 4 // 8


def check_frame_memory(width, height, k, png=False):
    """RenderOptionError when a frame of width x height (saved as a PNG: png) needs more memory than
    is available."""
    need = frame_memory_bytes(width, height, k) + (width * height * PNG_BYTES_PER_PIXEL if png else 0)
    avail = available_memory_bytes()
    if avail is not None and need > avail:
        raise RenderOptionError(f"image {width}x{height} at k={k} needs about {need / 2**30:.1f} GiB"
                                f"{' with its PNG' if png else ''} but only {avail / 2**30:.1f} GiB of memory "
                                f"is available; render a smaller image")


# The options Renderer.with_options changes on a built renderer.
FRAME_OPTIONS = ("k", "step", "ert", "epsilon", "blend", "shading", "preintegrated", "jitter", "block_size",
                 "tile_size", "lanes")


class Renderer:
    """Preprocesses `volume` once (or loads its cached index) and renders frames of it.

    k bounds Phase I's lists (0: image order); step is in smallest voxel spacings; ert is the early
    termination opacity; epsilon the opacity that still counts as transparent. blend, shading,
    jitter and preintegrated pick the rendering mode; block_size, tile_size and lanes only split
    the work (never the image). Every option, with its range: docs/python.md."""

    def __init__(self, volume, k=70, subcube=DEFAULT_SUBCUBE, step=0.5, ert=0.99, epsilon=0.0, device=None,
                 cache=True, cache_dir=None, verify_cache=False, blend="composite", shading=None, jitter=None,
                 preintegrated=False,
                 block_size=None, tile_size=DEFAULT_TILE, lanes=None, progress=None):
        # Checked before preprocessing, which can take minutes.
        self._set_options(k=k, step=step, ert=ert, epsilon=epsilon, blend=blend, shading=shading,
                          preintegrated=preintegrated, jitter=jitter, tile_size=tile_size, lanes=lanes)
        self.volume = volume
        self.progress = progress
        self.index = build_index(volume, subcube=subcube, cache=cache, cache_dir=cache_dir, progress=progress,
                                 verify=verify_cache)
        self.rt = device if isinstance(device, clrt.Runtime) else clrt.default_runtime(device)
        idx = self.index
        check_index(idx)
        self.block_size = self._checked_block_size(block_size)
        self._bufs = {
            "brick_density": self.rt.to_device(idx.brick_density),
            "brick_gradient": self.rt.to_device(idx.brick_gradient),
            "brick_of": self.rt.to_device(idx.brick_of),
            # per-subcube density min/max (constant subcubes' values, the projections' leaps)
            "subcube_range": self.rt.to_device(idx.bono_levels[-1]),
        }
        self._tf_cache = (None, None)
        self.work_groups = self.rt.compute_units
        self._cache_dir = cache_dir
        self._resolve_lanes()

    def _set_options(self, k, step, ert, epsilon, blend, shading, preintegrated, jitter, tile_size, lanes):
        """Check and set the frame options that need neither the index nor the device."""
        self.k = k
        self.tile_size = _check_choice("tile_size", tile_size, TILE_SIZES)
        self._lanes_asked = None if lanes is None else _check_choice("lanes", lanes, LANE_CHOICES, "or None")
        self.step = _check_positive("step", step)
        self.ert = float(ert)
        if not 0.0 < self.ert <= 1.0:
            raise RenderOptionError(f"ert (early ray termination opacity) must lie in (0, 1], got {ert!r}")
        self.epsilon = float(epsilon)
        if not 0.0 <= self.epsilon < 1.0:
            raise RenderOptionError(f"epsilon must lie in [0, 1), got {epsilon!r}")
        self.mode = rendering_mode(blend, shading, preintegrated)
        if jitter is not None and (isinstance(jitter, bool) or not isinstance(jitter, (int, np.integer))
                                   or not 0 <= jitter < 2**31):
            raise RenderOptionError(f"jitter must be None or an integer seed in [0, 2^31), got {jitter!r}")
        self.jitter = None if jitter is None else int(jitter)

    def _checked_block_size(self, block_size):
        idx = self.index
        if block_size is not None:
            ratio = _check_int("block_size", block_size, idx.subcube) // idx.subcube
            if block_size % idx.subcube or ratio & (ratio - 1) or ratio.bit_length() - 1 > idx.depth:
                raise RenderOptionError(
                    f"block_size must be the subcube size ({idx.subcube}) times a power of two, at most "
                    f"{idx.subcube << idx.depth} for this volume, got {block_size!r}")
        return block_size

    def _resolve_lanes(self):
        from .variants import default_lanes     # probed once per device and kernel, then cached
        self.lanes = default_lanes(self.rt, self._cache_dir) if self._lanes_asked is None else self._lanes_asked

    def with_options(self, **changes):
        """A Renderer of the same volume, index, device and device buffers with some of the options
        in FRAME_OPTIONS changed (checked as the constructor checks them): no preprocessing, no
        upload, the kernels already built reused. The last TF's classification is kept where the
        new options leave it valid."""
        unknown = sorted(set(changes) - set(FRAME_OPTIONS))
        if unknown:
            raise RenderOptionError(f"with_options cannot change {', '.join(map(repr, unknown))}; "
                                    f"it changes {', '.join(FRAME_OPTIONS)}")
        options = {"k": self.k, "step": self.step, "ert": self.ert, "epsilon": self.epsilon,
                   "blend": self.blend, "shading": self.shading, "preintegrated": self.preintegrated,
                   "jitter": self.jitter, "block_size": self.block_size, "tile_size": self.tile_size,
                   "lanes": self._lanes_asked, **changes}
        new = copy.copy(self)
        block_size = options.pop("block_size")
        new._set_options(**options)
        new.block_size = new._checked_block_size(block_size)
        new._resolve_lanes()
        return new

    @property
    def k(self):
        """Blocks per tile list (Phase I); may be changed between frames, checked like the argument."""
        return self._k

    @k.setter
    def k(self, value):
        self._k = _check_int("k", value, 0, MAX_K)

    blend = property(lambda self: self.mode.blend)
    shading = property(lambda self: self.mode.shading_params)
    preintegrated = property(lambda self: self.mode.preintegrated)

    def _kernel_defines(self):
        """The Phase II kernel's build constants for this volume and the current options."""
        return {"SUBCUBE": self.index.subcube, "LOG2_SUBCUBE": int(np.log2(self.index.subcube)),
                   "DENSITY_T": _C_TYPES[str(self.index.dtype)], "GRAD_T": "ushort", "FINE": FINE,
                   **self.mode.defines, "JITTER": int(self.jitter is not None),
                   "LANES": self.lanes, "LOG2_TILE": self.tile_size.bit_length() - 1,
                   "SUBCUBE_RANGE_STRIDE": self.index.bono_levels[-1].shape[-1]}

    def _kernel(self):
        """The Phase II kernel built for this volume and the current blend/shading/jitter options."""
        return self.rt.kernel("render.cl", "render", self._kernel_defines())

    def classification(self, tf):
        """Per-TF state (classes, masks, candidate blocks, classified table), kept for the last TF."""
        key = (tf.fingerprint(), self.epsilon, self.step, self.mode)
        if self._tf_cache[0] != key:
            cls = classify(self.index, tf, self.epsilon, density_only=self.mode.density_only, progress=self.progress)
            table = self.mode.table(tf, self.step)
            bufs = {"mask": self.rt.to_device(cls.subcube_mask), "table": self.rt.to_device(table)}
            self._tf_cache = (key, (cls, bufs))
        return self._tf_cache[1]

    def render(self, tf, camera, crop=None, clip=()):
        """One frame of `tf` seen by `camera`. crop: a world box ((x0, x1), (y0, y1), (z0, z1)) or
        the 6 numbers flat; clip: up to six planes (point, normal), each keeping the points p with
        (p - point)·normal >= 0. Samples outside are transparent (clip.py, docs/python.md)."""
        region = crop if isinstance(crop, Region) and not clip else Region(crop, clip)
        if not isinstance(tf, TransferFunction):
            raise TilecastError(f"render needs a TransferFunction, got {type(tf).__name__}")
        if not isinstance(camera, Camera):
            raise TilecastError(f"render needs a Camera, got {type(camera).__name__}")
        check_sample_reach(self.index.shape, self.index.spacing, camera, self.step)
        w, h = camera.width, camera.height
        check_frame_memory(w, h, self.k)
        t_start = time.perf_counter()
        cls, tf_bufs = self.classification(tf)
        t_phase1 = time.perf_counter()
        k = self.k if self.mode.uses_lists else 0
        if self.block_size is not None:
            levels = (self.block_size // self.index.subcube).bit_length() - 1
        else:
            levels = choose_block_levels(cls, camera, self.tile_size) if k else 0
        lists = build_tile_lists(cls, camera, k, blocks=cls.blocks_above(levels), tile=self.tile_size,
                                 region=None if region.empty else region)

        fine_x, fine_y = -(-w // FINE), -(-h // FINE)
        ztiles = zorder_tiles(fine_x, fine_y)
        weights = _fine_tile_weights(lists, fine_x, fine_y)[ztiles]
        tasks = geometric_tasks(weights, self.work_groups)
        phase1_seconds = time.perf_counter() - t_phase1

        fp = self._frame_params(tf, camera, lists, fine_x, fine_y, len(tasks), k, region)
        check_launch_inputs(self.index, cls, lists, ztiles, tasks)
        rt = self.rt
        image = np.empty((h, w, 4), np.float32)
        n_items = self.work_groups * FINE * FINE
        counters = np.zeros((n_items, N_COUNTERS), np.uint64)
        owner = np.full(max(len(tasks), 1), -1, np.int32)
        args = {"fp": rt.to_device(fp), "brick_density": self._bufs["brick_density"],
                "brick_gradient": self._bufs["brick_gradient"], "brick_of": self._bufs["brick_of"],
                "subcube_mask": tf_bufs["mask"], "subcube_range": self._bufs["subcube_range"],
                "table": tf_bufs["table"], "tile_offsets": rt.to_device(lists.offsets),
                "tile_blocks": rt.to_device(lists.entries), "blocks": rt.to_device(lists.blocks),
                "fine_tiles": rt.to_device(ztiles), "tasks": rt.to_device(tasks),
                "task_counter": rt.to_device(np.zeros(1, np.int32), writable=True),
                "task_owner": rt.to_device(owner, writable=True), "image": rt.empty(image.nbytes),
                "counters": rt.empty(counters.nbytes)}
        defines = self._kernel_defines()
        kernel = rt.kernel("render.cl", "render", defines)
        launch_args = [args[name] for name in RENDER_KERNEL_ARGS]
        setup_seconds = 0.0
        if rt.first_launch("render.cl", "render", defines):
            # Untimed: a launch whose groups find the task counter past the last task, so that the
            # runtime's build at a kernel's first launch stays out of Phase II's time.
            t_setup = time.perf_counter()
            done = rt.to_device(np.array([len(tasks)], np.int32), writable=True)
            launch_args[RENDER_KERNEL_ARGS.index("task_counter")] = done
            kernel(rt.queue, (n_items,), (FINE * FINE,), *launch_args)
            rt.finish()
            launch_args[RENDER_KERNEL_ARGS.index("task_counter")] = args["task_counter"]
            setup_seconds = time.perf_counter() - t_setup
        rt.finish()
        t_phase2 = time.perf_counter()
        kernel(rt.queue, (n_items,), (FINE * FINE,), *launch_args)
        rt.finish()
        phase2_seconds = time.perf_counter() - t_phase2
        rt.read(args["image"], image)
        rt.read(args["counters"], counters)
        rt.read(args["task_owner"], owner)
        stats = self._stats(counters, owner, lists, tasks, phase1_seconds, phase2_seconds,
                            t_phase1 - t_start)
        stats["kernel_setup_seconds"] = setup_seconds
        stats["block_size"] = self.index.subcube << levels
        stats["lanes"] = self.lanes
        stats["tile_size"] = self.tile_size
        stats["region"] = region.describe()
        return Frame(image, stats)

    def _frame_params(self, tf, camera, lists, fine_x, fine_y, n_tasks, k, region=None):
        idx = self.index
        sz, sy, sx = idx.spacing
        spacing_xyz = np.array([sx, sy, sz])
        fp = np.zeros((), FRAME_DTYPE)
        fp["eye"] = camera.eye / spacing_xyz
        fp["inv_spacing"] = 1.0 / spacing_xyz
        fp["forward"], fp["right"], fp["up"], fp["tan_x"], fp["tan_y"] = camera.ray_basis()
        fp["delta"] = self.step * min(idx.spacing)
        fp["ert"] = self.ert
        (dlo, dhi), (glo, ghi) = tf.density_range, tf.gradient_range
        nd, ng = tf.shape
        fp["density_lo"], fp["density_scale"] = dlo, _scale_rounded_up(nd / (dhi - dlo))
        fp["gradient_lo"], fp["gradient_scale"] = glo, _scale_rounded_up(ng / (ghi - glo))
        fp["gradient_unit"] = idx.gradient_unit
        fp["width"], fp["height"] = camera.width, camera.height
        fp["tiles_x"] = lists.tiles_x
        fp["fine_x"] = fine_x
        fp["n_tasks"], fp["k"], fp["nd"], fp["ng"] = n_tasks, k, nd, ng
        fp["size"] = idx.shape[::-1]
        fp["grid"] = idx.grid[::-1]
        fp["spacing"] = spacing_xyz
        for key, v in (self.shading or {}).items():
            fp[key] = v
        fp["jitter_seed"] = self.jitter or 0
        fp["last_brick"] = idx.n_bricks - 1
        region = region or Region()
        fp["box_lo"], fp["box_hi"], planes = region.kernel_cuts(spacing_xyz, idx.shape[::-1])
        fp["n_planes"] = len(planes)
        fp["planes"][:planes.size] = planes.reshape(-1)
        return fp

    def _stats(self, counters, owner, lists, tasks, phase1_s, phase2_s, classify_s):
        per_item = counters.reshape(self.work_groups, FINE * FINE, N_COUNTERS)
        col = {name: len(COUNTER_FIELDS) + i for i, name in enumerate(GROUP_COUNTER_FIELDS)}
        # Summed over a group's work-items: the ray counters, and the tasks (only work-item 0 counts them).
        per_group = per_item[:, :, :col["tasks"] + 1].astype(np.int64).sum(axis=1)
        busy = _group_busy_shares(per_item[:, 0, col["clock_start"]], per_item[:, 0, col["clock_end"]])
        totals = {name: int(per_group[:, c].sum()) for c, name in enumerate(COUNTER_FIELDS)}
        comp = totals["compositions_k"] + totals["compositions_beyond"]
        trav = totals["traversal_k"] + totals["traversal_beyond"]
        counts = lists.counts()
        return {
            "phase1_seconds": phase1_s, "phase2_seconds": phase2_s, "classify_seconds": classify_s,
            "k": self.k, **totals, "compositions": comp, "traversal_steps": trav,
            "esl_efficiency": comp / (comp + trav) if comp + trav else 0.0,
            "beyond_k_share": totals["compositions_beyond"] / comp if comp else 0.0,
            "work_groups": self.work_groups, "tasks": int(len(tasks)),
            "per_group": {name: per_group[:, c].tolist() for c, name in enumerate(COUNTER_FIELDS)}
            | {"tasks": per_group[:, col["tasks"]].tolist()},
            "group_busy_shares": busy,
            "task_owner": owner[:len(tasks)].tolist(),
            "list_entries": int(lists.entries.size), "list_blocks": int(lists.blocks.size),
            "full_lists": int((counts >= self.k).sum()) if self.k else int(counts.size),
            "skipped_blocks": int(lists.skipped_blocks),
            "tiles": int(counts.size),
        }


def _group_busy_shares(start, end):
    """Each work-group's busy span (start to finding the task list empty, in the device's cycle
    counter) as a share of the whole Phase II span, first start to last finish; None where the device
    has no counter. With dynamic tasks these stay near 1 even where the work per group differs, as it
    does when the cores run at different speeds."""
    start, end = start.astype(np.int64), end.astype(np.int64)
    if not start.all() or not (end > start).all():
        return None
    span = end.max() - start.min()
    return ((end - start) / span).tolist()


def _scale_rounded_up(scale):
    """Bins per unit as the float32 at or above the exact value: the kernel bins (v - lo) * scale, and
    a scale rounded down would drop a value lying exactly on a bin boundary (piecewise-constant data
    puts whole rays there) into the bin below, where floor((v - lo) / (hi - lo) * n) does not."""
    s32 = np.float32(scale)
    return np.nextafter(s32, np.float32(np.inf)) if float(s32) < scale else s32


def _require(ok, what):
    if not ok:
        raise TilecastError(f"internal consistency check failed before launch: {what}")


def check_index(index):
    """The brick ids the kernel reads through brick_of, once per index (VolumeIndex.load already
    rebuilds a cached index that fails this; an index made in memory is checked here)."""
    _require(index.brick_ids_valid(), "brick ids")


def check_launch_inputs(index, cls, lists, ztiles, tasks):
    """Every index the kernel derives from this frame's host data, checked before launch, so that a
    Phase I bug raises here instead of reading out of bounds on the device."""
    off = lists.offsets
    n_tiles = lists.tiles_x * lists.tiles_y
    _require(off.shape == (n_tiles + 1,) and off[0] == 0 and off[-1] == lists.entries.size
             and (np.diff(off) >= 0).all(), "tile list offsets")
    _require(lists.entries.size == 0 or (lists.entries.min() >= 0 and lists.entries.max() < lists.blocks.size),
             "block ids on tile lists")
    size_xyz = np.array(index.shape[::-1]) - 1
    b = lists.blocks
    _require(b.size == 0 or ((b["lo"] >= 0).all() and (b["hi"] <= size_xyz).all() and (b["lo"] <= b["hi"]).all()),
             "block boxes inside the volume")
    _require(np.array_equal(np.sort(ztiles), np.arange(ztiles.size)), "Z-ordered fine tiles form a permutation")
    _require(tasks.size == 0 or (tasks[0, 0] == 0 and tasks[-1, 1] == ztiles.size
                                 and (tasks[1:, 0] == tasks[:-1, 1]).all() and (tasks[:, 1] > tasks[:, 0]).all()),
             "task ranges cover the fine tiles")
    _require(cls.subcube_mask.size == index.brick_of.size, "subcube masks")


def _fine_tile_weights(lists, fine_x, fine_y):
    """Per fine tile: summed block weights over its list tiles' lists, plus one per tile so that empty
    regions (every list empty, or k = 0) still weigh the cost of their rays."""
    per = FINE // lists.tile
    w = lists.tile_weights().reshape(lists.tiles_y, lists.tiles_x) + 1
    padded = np.zeros((fine_y * per, fine_x * per), np.int64)
    padded[:w.shape[0], :w.shape[1]] = w
    return padded.reshape(fine_y, per, fine_x, per).sum(axis=(1, 3)).reshape(-1)


def _check_int(name, v, lo, hi=None):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo or (hi is not None and v > hi):
        bound = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise RenderOptionError(f"{name} must be an integer {bound}, got {v!r}")
    return int(v)


def check_sample_reach(shape, spacing, camera, step):
    """Refuse a view whose farthest sample lies more steps from the eye than the kernel's float32
    sample index resolves (options.MAX_SAMPLE_INDEX): such a frame would hang or come out wrong."""
    step = _check_positive("step", step)        # (the Renderer checks it too, after this is asked)
    sz, sy, sx = spacing
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], np.float64)
    extent = (np.array(tuple(shape)[::-1]) - 1) * np.array([sx, sy, sz])
    reach = np.linalg.norm(corners * extent - camera.eye, axis=1).max() / (step * min(spacing))
    if not reach <= MAX_SAMPLE_INDEX:
        raise RenderOptionError(
            f"the far side of the volume lies {reach:.3g} samples from the eye (step {step:g} x smallest spacing "
            f"{min(spacing):g}, eye at {', '.join(f'{v:.6g}' for v in camera.eye)}); tilecast resolves at most "
            f"{MAX_SAMPLE_INDEX} (2^{MAX_SAMPLE_INDEX.bit_length() - 1}) samples along a ray in float32: "
            f"use a larger step or move the eye closer")


def _check_choice(name, v, choices, also=""):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v not in choices:
        raise RenderOptionError(f"{name} must be one of {', '.join(map(str, choices))}{' ' + also if also else ''}, "
                                f"got {v!r}")
    return int(v)


def _check_positive(name, v):
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise RenderOptionError(f"{name} must be a positive number, got {v!r}") from None
    if not (np.isfinite(f) and f > 0):
        raise RenderOptionError(f"{name} must be a positive number, got {v!r}")
    return f
