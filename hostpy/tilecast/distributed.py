"""Sort-last distributed rendering over MPI: each rank reads, indexes and renders only its brick.

Started under MPI (`mpiexec -n N tilecast render ...`, or `DistributedRenderer` from Python with
mpi4py), the volume is split into N bricks along the subcube grid by a kd split (longest axis
first, ranks in proportion), each rank reads its brick from the file with the vertex halo that
trilinear samples and central differences need, builds its own index, renders its brick's interior
on the global sample grid (the camera shifted into the brick's frame), and the premultiplied
partial images are composited front to back in the kd tree's visibility order for the eye by
binary swap (a pre-fold for a rank count that is not a power of two), then gathered on rank 0.
docs/distributed.md has the design, its costs and the measurements.

This module imports nothing heavy and never imports mpi4py unless the process was started by an
MPI launcher (launched_size) or is handed a communicator."""
from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from .errors import RenderOptionError, TilecastError
from .volume import subcube_grid

# Launchers' world-size variables: Open MPI, MPICH / Intel MPI (PMI), PMIx (MPICH's hydra, Slurm).
LAUNCHER_SIZE_VARS = ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_SIZE", "MPI_LOCALNRANKS")
# Shared brick faces sit this many voxels below the subcube boundary. Each brick keeps the closed
# box [a - FACE_SHIFT, b - FACE_SHIFT] (the crop box includes its faces), so only a sample within
# float32 rounding of the shifted face is seen by both bricks or neither. An axis-aligned view puts
# whole rows of samples on integer or half-integer positions; this offset is far from those and far
# above the kernel's rounding (~2e-4 voxels at 2048), and needs one more halo vertex below the brick.
FACE_SHIFT = 0.0123
HALO_BELOW, HALO_ABOVE = 2, 1        # vertices beyond [a, b]: a-1 is sampled, its gradient needs a-2


class DistributedError(TilecastError):
    """A rank failed (reading its brick, memory, kernel build, ...): raised on every rank alike."""


def launched_size(environ=None):
    """World size from the MPI launcher's environment (0 when not started by one): cheap, no import."""
    env = os.environ if environ is None else environ
    for name in LAUNCHER_SIZE_VARS:
        try:
            n = int(env.get(name, ""))
        except ValueError:
            continue
        if n > 0:
            return n
    return 0


def world_comm():
    """mpi4py's COMM_WORLD, or DistributedError saying how to install it."""
    try:
        from mpi4py import MPI
    except ImportError as e:
        raise DistributedError(f"started by an MPI launcher ({launched_size()} ranks) but mpi4py cannot be "
                               f"imported ({e}); install it with pip install 'tilecast[mpi]'") from None
    return MPI.COMM_WORLD


# ------------------------------------------------------------------ decomposition (pure numpy)

@dataclass
class Brick:
    """One rank's part. lo, hi: the interior's first and last vertex per axis (z, y, x), hi on the
    next brick's face (shared); empty bricks (more ranks than subcubes) have lo = hi = None.
    data_lo, data_hi: the vertex slice read from the file, halo included (hi exclusive)."""
    rank: int
    lo: tuple | None
    hi: tuple | None
    data_lo: tuple | None = None
    data_hi: tuple | None = None

    @property
    def empty(self):
        return self.lo is None

    def faces(self, shape_zyx):
        """(lo, hi) of the kept box in global vertex coordinates: shared faces shifted by FACE_SHIFT,
        faces on the volume's box left where they are."""
        lo = np.array([a - FACE_SHIFT if a > 0 else 0.0 for a in self.lo])
        hi = np.array([b - FACE_SHIFT if b < n - 1 else float(n - 1) for b, n in zip(self.hi, shape_zyx)])
        return lo, hi


@dataclass
class Split:
    """kd node: vertex coordinate `plane` (global, z/y/x axis `axis`, faces shifted) between `low` and `high`."""
    axis: int
    plane: float
    low: object
    high: object


def decompose(shape_zyx, n_ranks, subcube=8, spacing_zyx=(1.0, 1.0, 1.0)):
    """(bricks, tree): n_ranks bricks over the subcube grid of a volume by a kd split, each node's
    ranks divided in half (rounded down) and its box along its longest world axis (among those at
    least two subcubes long) in proportion to the ranks. Ranks follow the tree's leaves in order."""
    shape = tuple(int(n) for n in shape_zyx)
    if n_ranks < 1:
        raise RenderOptionError(f"the number of ranks must be at least 1, got {n_ranks}")
    grid = subcube_grid(shape, subcube)
    spacing = np.asarray(spacing_zyx, np.float64)
    bricks = []

    def leaf(box):
        rank = len(bricks)
        if box is None:
            bricks.append(Brick(rank, None, None))
        else:
            lo = tuple(int(s0 * subcube) for s0, _ in box)
            hi = tuple(int(min(s1 * subcube, n - 1)) for (_, s1), n in zip(box, shape))
            d_lo = tuple(max(a - HALO_BELOW, 0) for a in lo)
            d_hi = tuple(min(b + HALO_ABOVE, n - 1) + 1 for b, n in zip(hi, shape))
            bricks.append(Brick(rank, lo, hi, d_lo, d_hi))
        return rank

    def build(box, n):
        if n == 1:
            return leaf(box)
        n_low = n // 2
        lengths = [] if box is None else [(s1 - s0) for s0, s1 in box]
        splittable = [a for a, L in enumerate(lengths) if L >= 2]
        if not splittable:
            # Too few subcubes for the ranks: one keeps the box, the others get nothing to render.
            return Split(0, np.inf, build(box, n_low), build(None, n - n_low))
        world = [lengths[a] * subcube * spacing[a] for a in range(3)]
        axis = max(splittable, key=lambda a: (world[a], -a))
        s0, s1 = box[axis]
        cut = s0 + min(max(int(round((s1 - s0) * n_low / n)), 1), s1 - s0 - 1)
        low = tuple((s0, cut) if a == axis else box[a] for a in range(3))
        high = tuple((cut, s1) if a == axis else box[a] for a in range(3))
        return Split(axis, cut * subcube - FACE_SHIFT, build(low, n_low), build(high, n - n_low))

    tree = build(tuple((0, g) for g in grid), int(n_ranks))
    return bricks, tree


def visibility_order(tree, eye_vertex_zyx):
    """Ranks front to back for an eye at this global vertex position (z, y, x): at each kd split the
    side holding the eye first. Any ray meets the bricks in an order consistent with this one."""
    eye = np.asarray(eye_vertex_zyx, np.float64)
    out, stack = [], [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, Split):
            near, far = (node.low, node.high) if eye[node.axis] < node.plane else (node.high, node.low)
            stack += [far, near]
        else:
            out.append(node)
    return out


def over(front, back):
    """Premultiplied front-to-back compositing of (..., 4) RGBA images: C = Cf + (1 - Af) Cb, likewise A."""
    return front + (1.0 - front[..., 3:4]) * back


def fold_plan(n):
    """Binary swap over n ordered participants: (pairs, survivors). A pre-fold merges positions
    (2i, 2i+1) for the first n - 2^floor(log2 n) pairs into 2i, leaving a power of two of survivors
    in visibility order."""
    p = 1 << (int(n).bit_length() - 1)
    extra = n - p
    pairs = [(2 * i, 2 * i + 1) for i in range(extra)]
    survivors = [2 * i for i in range(extra)] + list(range(2 * extra, n))
    return pairs, survivors


def swap_rows(height, n_survivors, index):
    """Rows [r0, r1) that survivor `index` of a power-of-two count holds after binary swap, and per
    round (partner index, kept rows, sent rows). The front partner keeps the upper half."""
    r0, r1, rounds = 0, height, []
    bit = 1
    while bit < n_survivors:
        # Round b merges neighbouring groups of b survivors (adjacent in visibility order: over is
        # associative, not commutative); both groups hold the same rows, which the pair halves.
        partner = index ^ bit
        mid = (r0 + r1) // 2
        keep, send = ((r0, mid), (mid, r1)) if index < partner else ((mid, r1), (r0, mid))
        rounds.append((partner, keep, send))
        r0, r1 = keep
        bit <<= 1
    return (r0, r1), rounds


def nonzero_rect(image, r0=0, r1=None):
    """(y0, y1, x0, x1) bounding the pixels of image[r0:r1] that are not all zero (global rows), or None."""
    r1 = image.shape[0] if r1 is None else r1
    if r1 <= r0:
        return None
    live = image[r0:r1].any(axis=2)
    rows, cols = np.flatnonzero(live.any(axis=1)), np.flatnonzero(live.any(axis=0))
    if rows.size == 0:
        return None
    return (r0 + int(rows[0]), r0 + int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1)


def clip_rect(rect, r0, r1):
    if rect is None:
        return None
    y0, y1 = max(rect[0], r0), min(rect[1], r1)
    return (y0, y1, rect[2], rect[3]) if y0 < y1 else None


# ------------------------------------------------------------------ reading a brick

def open_lazily(path, background=None):
    """tilecast.load(path) without its pass over all the data for the value range: the voxels stay
    mapped (raw, npy, nrrd) or as the reader's slab source; gzip data is decompressed (it cannot be
    seeked). The range is set from the bricks' ranges by the caller (DistributedRenderer)."""
    from . import io
    return io.load(path, background=background, mmap=True, cache=False, range_pass=False)


def read_brick(data, brick):
    """The brick's vertices (halo included) as an in-memory array, read a slab of z at a time."""
    (z0, y0, x0), (z1, y1, x1) = brick.data_lo, brick.data_hi
    out = np.empty((z1 - z0, y1 - y0, x1 - x0), np.dtype(data.dtype))
    per_z = max(1, (64 << 20) // max((y1 - y0) * (x1 - x0) * out.itemsize, 1))
    for z in range(z0, z1, per_z):
        rows = data[z:min(z + per_z, z1)]
        out[z - z0:z - z0 + rows.shape[0]] = np.asarray(rows)[:, y0:y1, x0:x1]
        del rows
    return out


# ------------------------------------------------------------------ the distributed renderer

class _Phase:
    """Collective error agreement: every rank reports ok or its error; all raise the first one."""

    def __init__(self, comm):
        self.comm = comm

    def agree(self, error):
        errors = self.comm.allgather(None if error is None else f"{type(error).__name__}: {error}"
                                     if not isinstance(error, TilecastError) else str(error))
        for rank, msg in enumerate(errors):
            if msg is not None:
                raise DistributedError(f"rank {rank} of {len(errors)}: {msg}")

    def run(self, fn, *args, **kw):
        result, error = None, None
        try:
            result = fn(*args, **kw)
        except (Exception, MemoryError) as e:      # any failure: every rank must hear of it
            error = e if not isinstance(e, MemoryError) else TilecastError("out of memory")
            if not isinstance(e, (TilecastError, MemoryError)):
                import traceback                   # not a reported input error: show where, on this rank
                traceback.print_exc()
        self.agree(error)
        return result


class DistributedRenderer:
    """Renders `path` over the ranks of `comm` (default: MPI.COMM_WORLD), each holding one brick.

    Keyword options are the Renderer's (k, step, ert, subcube, device, lanes, shading, jitter, ...);
    MIP / MinIP and pre-integration are refused: their partial images do not composite by `over`.
    render() returns the Frame on rank 0 and None on the others."""

    def __init__(self, path, comm=None, background=None, **options):
        self.comm = world_comm() if comm is None else comm
        self.rank, self.size = self.comm.Get_rank(), self.comm.Get_size()
        blend = options.get("blend", "composite")
        if blend != "composite" or options.get("preintegrated"):
            raise RenderOptionError(
                f"distributed rendering composites partial images front to back: blend={blend!r}"
                f"{' with pre-integration' if options.get('preintegrated') else ''} is not supported")
        self.phase = _Phase(self.comm)
        self.options = options
        self.subcube = options.get("subcube", 8)
        self.timings = {}
        t0 = time.perf_counter()
        lazy = self.phase.run(open_lazily, path, background)
        self.shape, self.spacing, self.name = tuple(lazy.shape), tuple(lazy.spacing), lazy.name
        self.bricks, self.tree = decompose(self.shape, self.size, self.subcube, self.spacing)
        self.brick = self.bricks[self.rank]
        self.data = self.phase.run(self._read, lazy)
        del lazy
        self.timings["read_seconds"] = time.perf_counter() - t0
        # The global value range (gradient steps and histogram bins depend on it) from the bricks'.
        lo, hi = self.phase.run(self._local_range)
        glo, ghi = -self.comm.allreduce(-lo, op=_mpi_op("MAX")), self.comm.allreduce(hi, op=_mpi_op("MAX"))
        self.value_range = (float(glo), float(ghi))
        self.background = float(glo) if background is None else float(background)
        t1 = time.perf_counter()
        self.renderer = self.phase.run(self._renderer)
        self.timings["index_seconds"] = time.perf_counter() - t1

    @property
    def extent_xyz(self):
        nz, ny, nx = self.shape
        sz, sy, sx = self.spacing
        return np.array([(nx - 1) * sx, (ny - 1) * sy, (nz - 1) * sz])

    def _read(self, lazy):
        if self.brick.empty:
            return None
        return read_brick(lazy.data, self.brick)

    def _local_range(self):
        if self.data is None:
            return np.inf, -np.inf
        from .volume import Volume
        vol = Volume(self.data, self.spacing, name=f"{self.name} brick {self.rank}")   # refuses NaN
        return vol.value_range

    def _renderer(self):
        from .render import Renderer
        from .volume import Volume
        if self.brick.empty:
            return None
        vol = Volume(self.data, self.spacing, background=self.background, name=f"{self.name}-brick{self.rank}",
                     known_range=self.value_range)
        return Renderer(vol, **self.options)

    def _origin_xyz(self):
        sz, sy, sx = self.spacing
        z, y, x = self.brick.data_lo
        return np.array([x * sx, y * sy, z * sz])

    def _region(self, crop, clip):
        """The brick's kept box (shifted shared faces) in its own world frame, intersected with the
        user's crop; the user's planes moved into that frame. None when nothing of it is kept."""
        from .clip import Region
        user = Region(crop, clip)
        flo, fhi = self.brick.faces(self.shape)
        sz, sy, sx = self.spacing
        s = np.array([sx, sy, sz])
        origin = self._origin_xyz()
        lo, hi = flo[::-1] * s - origin, fhi[::-1] * s - origin
        # Faces on the volume's box: beyond it by a voxel, so the volume box alone cuts there.
        at_lo = np.array([a == 0 for a in self.brick.lo[::-1]])
        at_hi = np.array([b == n - 1 for b, n in zip(self.brick.hi[::-1], self.shape[::-1])])
        lo, hi = np.where(at_lo, lo - s, lo), np.where(at_hi, hi + s, hi)
        if user.lo is not None:
            lo, hi = np.maximum(lo, user.lo - origin), np.minimum(hi, user.hi - origin)
            if (lo >= hi).any():
                return None
        planes = [(q - origin, n) for q, n in user.planes]
        return Region(np.stack([lo, hi], axis=1).reshape(-1), planes)

    def _local_camera(self, camera):
        from .camera import Camera
        o = self._origin_xyz()
        return Camera(camera.eye - o, camera.target - o, camera.up, camera.fov, camera.width, camera.height)

    def default_transfer_function(self, method="boundary"):
        """The automatic TF `tilecast render` takes without --tf, from the whole volume's histogram."""
        from .transfer import auto_transfer_function
        return auto_transfer_function(self.global_histogram(), method)

    def grey_ramp_transfer_function(self):
        from .transfer import grey_ramp_transfer_function
        return grey_ramp_transfer_function(self.global_histogram())

    def global_histogram(self):
        """The 2-D histogram build_index makes of the whole volume, from each rank's owned vertices."""
        if getattr(self, "_histogram", None) is None:
            self._histogram = _global_histogram(self)
        return self._histogram

    def render(self, tf, camera, crop=None, clip=()):
        """One frame; the Frame (full image, per-rank statistics in stats["ranks"]) on rank 0, None elsewhere."""
        t0 = time.perf_counter()
        frame = self.phase.run(self._render_local, tf, camera, crop, clip)
        t_render = time.perf_counter() - t0
        h, w = camera.height, camera.width
        image = frame.rgba if frame is not None else None
        sz, sy, sx = self.spacing
        eye_vertex = camera.eye[::-1] / np.array([sz, sy, sx])
        order = visibility_order(self.tree, eye_vertex)
        t1 = time.perf_counter()
        image, piece, comm_stats = self.phase.run(_composite, self.comm, image, order, h, w)
        t_comp = time.perf_counter() - t1
        local = {"rank": self.rank, "render_seconds": t_render, "composite_total_seconds": t_comp,
                 **comm_stats, "phase1_seconds": frame.stats["phase1_seconds"] if frame else 0.0,
                 "phase2_seconds": frame.stats["phase2_seconds"] if frame else 0.0,
                 "compositions": frame.stats["compositions"] if frame else 0,
                 "max_rss_bytes": _max_rss_bytes(),
                 "brick_vertices": None if self.brick.empty else [b - a for a, b in zip(self.brick.data_lo,
                                                                                         self.brick.data_hi)]}
        t2 = time.perf_counter()
        final = self.phase.run(_gather, self.comm, piece, h, w)
        local["gather_seconds"] = time.perf_counter() - t2
        ranks = self.comm.gather(local, root=0)
        if self.rank != 0:
            return None
        from .frame import Frame
        stats = {"ranks": ranks, "n_ranks": self.size, "visibility_order": order,
                 "frame_seconds": time.perf_counter() - t0,
                 "render_seconds": max(r["render_seconds"] for r in ranks),
                 "composite_seconds": max(r["composite_seconds"] for r in ranks),
                 "transfer_seconds": max(r["transfer_seconds"] + r["gather_seconds"] for r in ranks),
                 "compositions": sum(r["compositions"] for r in ranks),
                 "phase1_seconds": max(r["phase1_seconds"] for r in ranks),
                 "phase2_seconds": max(r["phase2_seconds"] for r in ranks)}
        return Frame(final, stats)

    def _render_local(self, tf, camera, crop, clip):
        """This rank's partial image, full size: rendered over the screen footprint of its kept box
        only (a Camera.window), the rest transparent."""
        if self.renderer is None:
            return None
        region = self._region(crop, clip)
        if region is None:
            return None
        cam = self._local_camera(camera)
        window = None if self.renderer.jitter is not None else footprint(cam, region.lo, region.hi)
        if window is None:             # the eye at or inside the box's depth range, or a jittered frame
            return self.renderer.render(tf, cam, crop=region)
        x0, y0, x1, y1 = window
        if x1 <= x0 or y1 <= y0:
            return None
        part = self.renderer.render(tf, cam.window(x0, y0, x1 - x0, y1 - y0), crop=region)
        from .frame import Frame
        image = np.zeros((cam.height, cam.width, 4), np.float32)
        image[y0:y1, x0:x1] = part.rgba
        return Frame(image, dict(part.stats, window=[x0, y0, x1 - x0, y1 - y0]))


def footprint(camera, lo, hi):
    """The pixels (x0, y0, x1, y1), ends exclusive, whose centre rays can meet the world box
    [lo, hi] (x, y, z), a pixel of margin each side; None when some corner is not in front of the
    eye (the projection does not bound the box then). Jittered frames are rendered whole: the
    kernel's jitter hashes the window's own pixel indices."""
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    i, j, depth = camera.project(corners)
    if (depth <= 1e-9 * max(1.0, float(np.abs(corners).max()))).any():
        return None
    x0 = int(np.clip(np.floor(i.min()) - 1, 0, camera.width))
    x1 = int(np.clip(np.ceil(i.max()) + 2, 0, camera.width))
    y0 = int(np.clip(np.floor(j.min()) - 1, 0, camera.height))
    y1 = int(np.clip(np.ceil(j.max()) + 2, 0, camera.height))
    return x0, y0, x1, y1


def _mpi_op(name):
    from mpi4py import MPI
    return getattr(MPI, name)


def _max_rss_bytes():
    import resource
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def _exchange(comm, partner, send_img, send_rect, recv_rows, stats):
    """Send send_img[rect] to partner and receive its rectangle for recv_rows; returns (rect, pixels)."""
    t = time.perf_counter()
    other = comm.sendrecv(send_rect, dest=partner, source=partner)
    buf_out = np.ascontiguousarray(send_img[send_rect[0]:send_rect[1], send_rect[2]:send_rect[3]]) \
        if send_rect is not None else np.empty(0, np.float32)
    buf_in = np.empty(0 if other is None else ((other[1] - other[0]) * (other[3] - other[2]) * 4), np.float32)
    comm.Sendrecv(buf_out, dest=partner, recvbuf=buf_in, source=partner)
    stats["bytes_sent"] += int(buf_out.nbytes)
    stats["transfer_seconds"] += time.perf_counter() - t
    if other is None:
        return None, None
    return other, buf_in.reshape(other[1] - other[0], other[3] - other[2], 4)


def _composite_into(image, rect, pixels, mine_in_front, stats):
    t = time.perf_counter()
    y0, y1, x0, x1 = rect
    mine = image[y0:y1, x0:x1]
    image[y0:y1, x0:x1] = over(mine, pixels) if mine_in_front else over(pixels, mine)
    stats["composite_seconds"] += time.perf_counter() - t


def _union(a, b):
    if a is None or b is None:
        return a if b is None else b
    return (min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3]))


def _composite(comm, image, order, h, w):
    """Binary swap with a pre-fold, in visibility order `order` (ranks front to back). Returns
    (image, (rows, rect) held, stats); rows None on a folded-away rank. Only each image's nonzero
    rectangle travels, so empty ranks and footprints cost a header."""
    rank = comm.Get_rank()
    stats = {"bytes_sent": 0, "transfer_seconds": 0.0, "composite_seconds": 0.0}
    if image is None:
        image = np.zeros((h, w, 4), np.float32)
    pos = order.index(rank)
    pairs, survivors = fold_plan(len(order))
    rect = nonzero_rect(image)
    for front, back in pairs:
        if pos == back:
            _exchange(comm, order[front], image, rect, None, stats)
            return None, None, stats
        if pos == front:
            got, px = _exchange(comm, order[back], image, None, None, stats)
            if got is not None:
                _composite_into(image, got, px, True, stats)
                rect = _union(rect, got)
    index = survivors.index(pos)
    rows, rounds = swap_rows(h, len(survivors), index)
    for partner_index, keep, send in rounds:
        partner = order[survivors[partner_index]]
        got, px = _exchange(comm, partner, image, clip_rect(rect, *send), keep, stats)
        rect = clip_rect(rect, *keep)
        if got is not None:
            _composite_into(image, got, px, index < partner_index, stats)
            rect = _union(rect, got)
    return image, (rows, rect, image), stats


def _gather(comm, piece, h, w):
    """Rank 0 assembles the survivors' row ranges (only their nonzero rectangles travel)."""
    rows, rect, image = piece if piece is not None else (None, None, None)
    send = None if rect is None else (rect, np.ascontiguousarray(image[rect[0]:rect[1], rect[2]:rect[3]]))
    parts = comm.gather(send, root=0)
    if comm.Get_rank() != 0:
        return None
    final = np.zeros((h, w, 4), np.float32)
    for part in parts:
        if part is not None:
            (y0, y1, x0, x1), px = part
            final[y0:y1, x0:x1] = px
    return final


def _global_histogram(dr):
    """What VolumeIndex's histogram attributes would be for the whole volume: each rank bins the
    vertices its brick owns (interior, the shared face to the next brick excluded) as preprocess
    does, the gradient bins use the global largest step, and the counts are summed."""
    from types import SimpleNamespace
    from .preprocess import (GRADIENT_STEPS, HIST_BINS, _density_bins, _gradient_scale, _gradient_unit,
                             _histogram_bins, gradient_magnitude, histogram_density_range)
    from .volume import Volume

    vmin, vmax = histogram_density_range(dr.value_range)
    dens_edges = np.linspace(vmin, vmax, HIST_BINS[0] + 1)
    probe = Volume(np.zeros((2, 2, 2), np.float32), dr.spacing, known_range=dr.value_range)
    unit = _gradient_unit(probe)
    scale = _gradient_scale(unit)
    dens_lut, lut_lo = None, 0
    if dr.data is not None and dr.data.dtype.kind in "ui":
        dens_lut = _histogram_bins(dens_edges, np.arange(int(dr.value_range[0]), int(dr.value_range[1]) + 1,
                                                         dtype=np.float64))
        lut_lo = int(dr.value_range[0])
    def local_counts():
        """Counts per (density bin, gradient step) of the owned vertices, a few z rows at a time
        (each with a one-row halo, so central differences see the same neighbours as in one piece)."""
        if dr.data is None:
            return np.zeros((HIST_BINS[0], 1), np.int64)
        b, data = dr.brick, dr.data
        own = [(a - d, (hi + 1 if hi == n - 1 else hi) - d) for a, hi, d, n in zip(b.lo, b.hi, b.data_lo, dr.shape)]
        (z0, z1), (y0, y1), (x0, x1) = own
        fine = np.zeros((HIST_BINS[0], 1), np.int64)
        chunk = max(1, (16 << 20) // max(data.shape[1] * data.shape[2], 1))
        for c0 in range(z0, z1, chunk):
            c1 = min(c0 + chunk, z1)
            h0, h1 = max(c0 - 1, 0), min(c1 + 1, data.shape[0])
            grad = gradient_magnitude(data[h0:h1], dr.spacing, scale)[c0 - h0:c1 - h0, y0:y1, x0:x1]
            grad /= np.float32(unit * scale)
            np.rint(grad, out=grad)
            q = np.minimum(grad, GRADIENT_STEPS, out=grad).astype(np.int64).reshape(-1)
            del grad
            dbin = _density_bins(data[c0:c1, y0:y1, x0:x1].reshape(-1), dens_edges, dens_lut, lut_lo)
            steps = max(int(q.max(initial=0)) + 1, fine.shape[1])
            if steps > fine.shape[1]:
                fine = np.pad(fine, ((0, 0), (0, steps - fine.shape[1])))
            fine += np.bincount(dbin * steps + q, minlength=HIST_BINS[0] * steps).reshape(HIST_BINS[0], steps)
        return fine

    fine = dr.phase.run(local_counts)
    used_local = np.flatnonzero(fine.any(axis=0))
    top = dr.comm.allreduce(int(used_local[-1]) if used_local.size else -1, op=_mpi_op("MAX"))
    gmax = float(np.float32(max(top, 0)) * unit) if top >= 0 else 0.0
    ghi = gmax if gmax > 0 else 1.0
    magnitudes = (np.arange(fine.shape[1], dtype=np.float32) * unit).astype(np.float64)
    gbin = _histogram_bins(np.linspace(0.0, ghi, HIST_BINS[1] + 1), magnitudes)
    hist = np.zeros(HIST_BINS, np.int64)
    np.add.at(hist.T, gbin[used_local], fine[:, used_local].T)
    total = np.empty_like(hist)
    dr.comm.Allreduce(hist, total, op=_mpi_op("SUM"))
    hist = total
    return SimpleNamespace(
        histogram=hist, background=dr.background, value_range=dr.value_range, gradient_max=gmax,
        hist_density_range=(float(vmin), float(vmax)), hist_gradient_range=(0.0, float(ghi)),
        histogram_edges=(np.linspace(vmin, vmax, HIST_BINS[0] + 1), np.linspace(0.0, ghi, HIST_BINS[1] + 1)))


def render(path, tf=None, camera=None, comm=None, crop=None, clip=(), **options):
    """Render `path` over the ranks of `comm` (default MPI.COMM_WORLD): the Frame on rank 0, None on
    the others. tf None: the automatic boundary TF of the whole volume; camera None: the default
    paper view (45, 102, far, 512²)."""
    from .camera import Camera
    dr = DistributedRenderer(path, comm=comm, **options)
    if tf is None:
        tf = dr.default_transfer_function()
    if camera is None:
        camera = Camera.paper_view(dr.extent_xyz)
    return dr.render(tf, camera, crop=crop, clip=clip)


def cmd_render(args):
    """`tilecast render` under an MPI launcher: the same options and output as the single-process
    command (cli.cmd_render), the volume read, indexed and rendered brick by brick."""
    import json
    from .atomic import atomic_write
    from .camera import Camera
    from .cli import _shading_arg, render_checks
    from .render import check_sample_reach

    comm = world_comm()
    phase = _Phase(comm)
    rank = comm.Get_rank()

    def checks():
        # The option checks run on every rank, so a bad option fails everywhere before any reading.
        out, bits, background, tf, _ = render_checks(args)
        return out, bits, background, tf, _shading_arg(args.shading)

    out, bits, background, tf, shading = phase.run(checks)
    dr = DistributedRenderer(args.volume, comm=comm, background=args.background, k=args.k, subcube=args.subcube,
                             step=args.step, ert=args.ert, device=args.device, cache=not args.no_cache,
                             verify_cache=args.verify_cache, blend=args.blend, block_size=args.block_size,
                             lanes=args.lanes, tile_size=args.tile_size, shading=shading, jitter=args.jitter,
                             preintegrated=args.preintegrated)
    width, height = args.size
    zen, azi = args.view

    def camera():
        cam = Camera.paper_view(dr.extent_xyz, zenith=zen, azimuth=azi, distance=args.distance, width=width,
                                height=height, fov=args.fov, target=getattr(args, "target", None))
        check_sample_reach(dr.shape, dr.spacing, cam, args.step)
        return cam

    cam = phase.run(camera)
    if tf is None:
        tf = dr.default_transfer_function(args.auto_tf or "boundary")
    frame = dr.render(tf, cam, crop=args.crop, clip=[(c[:3], c[3:]) for c in args.clip or ()])

    def write():
        if rank != 0:
            return
        if args.stats:
            stats = dict(frame.stats, volume=str(args.volume), width=width, height=height, view=[zen, azi],
                         distance=args.distance, read_seconds=dr.timings["read_seconds"],
                         index_seconds=dr.timings["index_seconds"])
            atomic_write(args.stats, lambda f: f.write(json.dumps(stats, indent=1).encode()))
        frame.save(out, background=background, alpha=args.alpha, bits=bits)

    phase.run(write)
    if rank == 0:
        s = frame.stats
        print(f"{out}: {width}x{height} on {dr.size} ranks, render {s['render_seconds'] * 1e3:.1f} ms, "
              f"compositing {s['composite_seconds'] * 1e3:.1f} ms, transfer {s['transfer_seconds'] * 1e3:.1f} ms, "
              f"{s['compositions']} compositions")
