"""Closed-loop channels (exogenous inputs -> performance outputs, by name) and frequency
grids: what a term names and samples, checked where it is declared."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np

from ..errors import ModelError

__all__ = ["Channel", "is_single_channel", "grid_from_spec", "validate_grid"]


@dataclass(frozen=True)
class Channel:
    """A closed-loop channel: exogenous inputs -> performance outputs (by name)."""

    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    name: str = ""

    def __post_init__(self):
        for attr in ("inputs", "outputs"):
            v = getattr(self, attr)
            object.__setattr__(self, attr, (v,) if isinstance(v, str) else tuple(v))
        if not self.name:
            object.__setattr__(self, "name",
                               f"{','.join(self.inputs)}->{','.join(self.outputs)}")

    @classmethod
    def coerce(cls, spec) -> "Channel":
        if isinstance(spec, Channel):
            return spec
        if isinstance(spec, dict):
            return cls(spec["inputs"], spec["outputs"], spec.get("name", ""))
        if isinstance(spec, (tuple, list)) and len(spec) == 2:
            return cls(spec[0], spec[1])
        raise ModelError(f"cannot read a channel from {spec!r}: give (inputs, outputs)")


def is_single_channel(channels) -> bool:
    """(inputs, outputs) with string members is one channel; a list of such is many."""
    return (isinstance(channels, (tuple, list)) and len(channels) == 2
            and all(isinstance(c, (str, tuple, list)) for c in channels)
            and (isinstance(channels[0], str) or all(isinstance(x, str) for x in channels[0]))
            and not isinstance(channels[0], (Channel, dict)))


def grid_from_spec(spec) -> np.ndarray:
    """Frequency grid from ``{"logspace": [a, b, n]}`` (decades, MATLAB logspace) or a list."""
    if isinstance(spec, dict):
        if "logspace" in spec:
            a, b, n = spec["logspace"]
            w = np.logspace(float(a), float(b), int(n))
        elif "values" in spec:
            w = np.asarray(spec["values"], float)
        else:
            raise ModelError(f"grid spec needs 'logspace' or 'values', got {list(spec)}")
    else:
        w = np.asarray(spec, float).ravel()
    validate_grid(w)
    return w


def validate_grid(w: Iterable[float]) -> np.ndarray:
    w = np.asarray(w, float).ravel()
    if w.size == 0:
        raise ModelError("frequency grid is empty")
    if w.size == 1:
        raise ModelError(f"frequency grid has one frequency ({w[0]:g} rad/s); give at least "
                         "two: the band-limited norm is taken from the first to the last")
    if not np.all(np.isfinite(w)):
        raise ModelError("frequency grid contains NaN or Inf")
    if np.any(w <= 0):
        raise ModelError(f"frequency grid must be positive (rad/s); min is {w.min():g}")
    if np.any(np.diff(w) <= 0):
        raise ModelError("frequency grid must be strictly increasing")
    return w
