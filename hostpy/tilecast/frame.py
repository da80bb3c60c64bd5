"""Frame: one rendered image and the counters of the frame that made it."""
from __future__ import annotations

import numpy as np

from .atomic import atomic_write


class Frame:
    """A rendered image: rgba (H, W, 4) float32, colour premultiplied (over black), and counters."""

    def __init__(self, rgba, stats):
        self.rgba, self.stats = rgba, stats

    def to_uint8(self):
        return (np.clip(self.rgba[..., :3], 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)

    def save(self, path):
        """PNG of the image over a black background (written to a temporary name, then renamed)."""
        from PIL import Image
        atomic_write(path, lambda f: Image.fromarray(self.to_uint8(), "RGB").save(f, format="PNG"))
