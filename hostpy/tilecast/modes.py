"""Rendering modes, one description each: which options combine, what the kernel is built with,
what table the transfer function becomes, how blocks are classified, and whether Phase I's lists
apply. The Renderer and the CLI ask the mode; none of them spells the rules out again."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import RenderOptionError
from .options import BLEND_NAMES
from .preintegration import preintegrated_table

DEFAULT_SHADING = {"ambient": 0.3, "diffuse": 0.7, "specular": 0.2, "shininess": 20.0}
# The largest shading weight or exponent: the kernels shade in float32, where a shininess of 1e300
# is infinite and made NaN pixels; weights up to this keep every colour finite.
SHADING_MAX = 1e6


@dataclass(frozen=True)
class RenderingMode:
    blend: str                      # one of options.BLEND_NAMES
    shading: tuple | None           # sorted (key, value) pairs of DEFAULT_SHADING's keys, or None
    preintegrated: bool

    @property
    def defines(self):
        """The kernel's build constants for this mode."""
        return {"BLEND": BLEND_NAMES.index(self.blend), "SHADING": int(self.shading is not None),
                "PREINT": int(self.preintegrated)}

    @property
    def uses_lists(self):
        """Front-to-back compositing takes Phase I's lists; the projections walk the whole volume."""
        return self.blend == "composite"

    @property
    def density_only(self):
        """Pre-integration classifies blocks by density alone (a segment's table spans its end values)."""
        return self.preintegrated

    @property
    def shading_params(self):
        return None if self.shading is None else dict(self.shading)

    def table(self, tf, step):
        """The (Nd, Ng, 4) float32 table the kernel looks samples (or segments) up in."""
        if self.preintegrated:
            return preintegrated_table(tf, step)
        # Projections show one sample's TF value: no opacity correction for the step.
        return tf.classified_table(step if self.blend == "composite" else 1.0)


def rendering_mode(blend="composite", shading=None, preintegrated=False):
    """The mode for these Renderer options, or RenderOptionError naming the combination refused."""
    if blend not in BLEND_NAMES:
        raise RenderOptionError(f"blend must be one of {', '.join(BLEND_NAMES)}, got {blend!r}")
    params = _shading_params(shading)
    if params is not None and blend != "composite":
        raise RenderOptionError("shading applies to blend 'composite' only")
    preintegrated = bool(preintegrated)
    if preintegrated and (blend != "composite" or params is not None):
        raise RenderOptionError("preintegrated applies to blend 'composite' without shading")
    return RenderingMode(blend, None if params is None else tuple(sorted(params.items())), preintegrated)


def _shading_params(shading):
    """None/False: off; True: DEFAULT_SHADING; a dict overriding some of its keys."""
    if shading is None or shading is False:
        return None
    params = dict(DEFAULT_SHADING)
    if isinstance(shading, dict):
        unknown = set(shading) - set(params)
        if unknown:
            raise RenderOptionError(f"unknown shading parameter(s) {sorted(unknown)}; known: {sorted(params)}")
        params.update(shading)
    elif shading is not True:
        raise RenderOptionError(f"shading must be None, True or a dict of {sorted(params)}, got {shading!r}")
    for key, v in params.items():
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise RenderOptionError(f"shading {key} must be a number, got {v!r}") from None
        low_ok = v > 0 if key == "shininess" else v >= 0
        if not (np.isfinite(v) and low_ok and v <= SHADING_MAX):
            interval = f"(0, {SHADING_MAX:g}]" if key == "shininess" else f"[0, {SHADING_MAX:g}]"
            raise RenderOptionError(f"shading {key} must be a number in {interval}, got {v!r}")
        params[key] = v
    return params
