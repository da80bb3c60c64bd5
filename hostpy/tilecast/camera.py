"""Camera: a pinhole with eye, target, up and vertical field of view; pixel (i, j), j counted
from the top, casts one ray through its centre."""
from __future__ import annotations

import copy

import numpy as np

from .errors import CameraError

PAPER_ZENITHS = (15.0, 45.0, 75.0)
PAPER_AZIMUTHS = (12.0, 102.0)
MAX_PIXELS = 16384 * 16384


def _vec3(name, v):
    try:
        a = np.asarray(v, dtype=np.float64).reshape(3)
    except (TypeError, ValueError):
        raise CameraError(f"camera {name} must be three numbers, got {v!r}") from None
    if not np.isfinite(a).all():
        raise CameraError(f"camera {name} must be finite, got {tuple(a)}")
    return a


def _fov(fov):
    try:
        f = float(fov)
    except (TypeError, ValueError):
        raise CameraError(f"camera fov must be a number of degrees, got {fov!r}") from None
    if not 0.0 < f < 180.0:
        raise CameraError(f"camera fov must lie in (0, 180) degrees, got {fov!r}")
    return f


class Camera:
    def __init__(self, eye, target, up=(0.0, 0.0, 1.0), fov=30.0, width=512, height=512):
        self.eye, self.target, self.up = _vec3("eye", eye), _vec3("target", target), _vec3("up", up)
        self.fov = _fov(fov)
        try:
            self.width, self.height = int(width), int(height)
        except (TypeError, ValueError):
            raise CameraError(f"camera width and height must be integers, got {width!r}, {height!r}") from None
        if self.width < 1 or self.height < 1 or self.width * self.height > MAX_PIXELS:
            raise CameraError(f"image size {self.width}x{self.height} must be at least 1x1 and at most "
                              f"{MAX_PIXELS} pixels")
        view = self.target - self.eye
        if np.linalg.norm(view) <= 1e-12 * max(1.0, np.linalg.norm(self.eye)):
            raise CameraError(f"camera eye {tuple(self.eye)} coincides with the target")
        self.forward = view / np.linalg.norm(view)
        right = np.cross(self.forward, self.up)
        if np.linalg.norm(right) <= 1e-9 * max(np.linalg.norm(self.up), 1e-300):
            raise CameraError(f"camera up {tuple(self.up)} is parallel to the view direction {tuple(self.forward)}")
        self.right = right / np.linalg.norm(right)
        self.true_up = np.cross(self.right, self.forward)
        self.tan_y = float(np.tan(np.radians(self.fov) / 2))
        self.tan_x = self.tan_y * self.width / self.height
        # A window (Camera.window) shows the pixels [x0, x0 + width) x [y0, y0 + height) of an image
        # of full_width x full_height; tan_x and tan_y stay those of the full image.
        self.offset = (0, 0)
        self.full_width, self.full_height = self.width, self.height

    def window(self, x0, y0, width, height):
        """The camera of the pixels [x0, x0 + width) x [y0, y0 + height) of this camera's image:
        each of its pixels casts the ray of that pixel of the full image (to float32 rounding in
        the kernel). A sort-last rank renders its brick's screen footprint so (distributed.py)."""
        try:
            x0, y0, width, height = (int(v) for v in (x0, y0, width, height))
        except (TypeError, ValueError):
            raise CameraError(f"window must be four integers x0, y0, width, height, got "
                              f"{(x0, y0, width, height)!r}") from None
        if not (0 <= x0 and 0 <= y0 and width >= 1 and height >= 1
                and x0 + width <= self.width and y0 + height <= self.height):
            raise CameraError(f"window {width}x{height} at ({x0}, {y0}) must lie inside the "
                              f"{self.width}x{self.height} image")
        win = copy.copy(self)
        win.width, win.height = width, height
        win.offset = (self.offset[0] + x0, self.offset[1] + y0)
        return win

    def ray_basis(self):
        """(forward, right, up, tan_x, tan_y) for the kernel's pixel rays: pixel (px, py) of this
        image looks along forward + u * right + v * up, u = (2 (px + 0.5) / width - 1) tan_x and
        v = (1 - 2 (py + 0.5) / height) tan_y; a window shifts forward and scales the tangents."""
        if self.offset == (0, 0) and (self.width, self.height) == (self.full_width, self.full_height):
            return self.forward, self.right, self.true_up, self.tan_x, self.tan_y
        (x0, y0), fw, fh = self.offset, self.full_width, self.full_height
        forward = (self.forward + ((2 * x0 + self.width - fw) / fw) * self.tan_x * self.right
                   + ((fh - self.height - 2 * y0) / fh) * self.tan_y * self.true_up)
        return forward, self.right, self.true_up, self.tan_x * self.width / fw, self.tan_y * self.height / fh

    @classmethod
    def paper_view(cls, volume, zenith=45.0, azimuth=102.0, distance="far", width=512, height=512, fov=30.0,
                   target=None):
        """Target at the box centre, eye at zenith phi from +z and azimuth theta from +x; "far" puts
        the bounding sphere just inside the view, "close" half as far. A number is a distance.
        target (x, y, z): look at that point instead, the eye moved with it (a pan)."""
        fov = _fov(fov)                       # checked first: a bad fov would otherwise show up as a bad eye
        ext = volume.extent_xyz if hasattr(volume, "extent_xyz") else np.asarray(volume, dtype=np.float64)
        centre = ext / 2
        radius = np.linalg.norm(ext) / 2
        far = radius / np.sin(np.radians(fov) / 2)
        if distance == "far":
            dist = far
        elif distance == "close":
            dist = far / 2
        else:
            try:
                dist = float(distance)
            except (TypeError, ValueError):
                raise CameraError(f"distance must be 'far', 'close' or a number, got {distance!r}") from None
            if not (np.isfinite(dist) and dist > 0):
                raise CameraError(f"distance must be a positive number of world units, got {distance!r}")
        phi, theta = np.radians(float(zenith)), np.radians(float(azimuth))
        direction = np.array([np.sin(phi) * np.cos(theta), np.sin(phi) * np.sin(theta), np.cos(phi)])
        up = (0.0, 0.0, 1.0) if abs(direction[2]) < 1 - 1e-9 else (0.0, 1.0, 0.0)
        if target is not None:
            centre = _vec3("target", target)
        return cls(centre + dist * direction, centre, up, fov, width, height)

    def pixel_rays(self):
        """(H*W, 3) unit directions, row-major from the top row (for tests and host-side tools)."""
        i = (np.arange(self.width) + self.offset[0] + 0.5) * (2.0 / self.full_width) - 1.0
        j = 1.0 - (np.arange(self.height) + self.offset[1] + 0.5) * (2.0 / self.full_height)
        u, v = np.meshgrid(i * self.tan_x, j * self.tan_y)
        d = self.forward + u[..., None] * self.right + v[..., None] * self.true_up
        return (d / np.linalg.norm(d, axis=-1, keepdims=True)).reshape(-1, 3)

    def project(self, points):
        """Continuous pixel-centre coordinates (i, j) of world points (N, 3), and their depth along
        the view axis (points at or behind the eye plane have depth <= 0 and meaningless i, j)."""
        rel = np.asarray(points, dtype=np.float64) - self.eye
        # Written out rather than `rel @ axis`: that goes to a BLAS gemv whose idle OpenBLAS threads
        # spin on the cores that PoCL's Phase II needs next.
        dot = lambda axis: rel[:, 0] * axis[0] + rel[:, 1] * axis[1] + rel[:, 2] * axis[2]
        z = dot(self.forward)
        safe = np.where(z > 0, z, 1.0)
        u = dot(self.right) / safe
        v = dot(self.true_up) / safe
        i = (u / self.tan_x + 1.0) * (self.full_width / 2.0) - 0.5 - self.offset[0]
        j = (1.0 - v / self.tan_y) * (self.full_height / 2.0) - 0.5 - self.offset[1]
        return i, j, z

    def __repr__(self):
        return (f"Camera(eye={tuple(np.round(self.eye, 3))}, target={tuple(np.round(self.target, 3))}, "
                f"fov={self.fov}, size={self.width}x{self.height})")
