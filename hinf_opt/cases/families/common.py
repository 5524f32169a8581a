"""What the generators share: their seeded random streams (the seed mixed with the family and
the sizes) and the checks of their size arguments."""


from __future__ import annotations


import numpy as np



__all__ = ["family_rng", "count_arg"]


def family_rng(seed, *salt: int) -> np.random.Generator:
    """A Generator from a non-negative int seed, mixed with the family's tag and sizes (so that
    the same seed gives unrelated draws for different sizes)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise TypeError(f"seed must be a non-negative int, got {seed!r}")
    return np.random.default_rng(np.random.SeedSequence([int(seed), *map(int, salt)]))


def count_arg(value, name: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer in {lo}..{hi}, got {value!r}")
    if not lo <= int(value) <= hi:
        raise ValueError(f"{name} must be in {lo}..{hi}, got {value}")
    return int(value)
