"""The binary encoding of PBIL: parameters on a grid of 2^bits levels per parameter (Gray
coded by default, optionally log-scaled), and the bit-level helpers of its saved state."""


from __future__ import annotations

import math
from typing import Any, Dict, List, Mapping, Sequence, Tuple, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray



FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IndexArray = NDArray[np.intp]

STATE_FORMAT = "hinf_opt.pbil_core/1"
_MAX_BITS = 52



# --------------------------------------------------------------------------------------------
# JSON helpers
# --------------------------------------------------------------------------------------------
def enc_float(v: float) -> Union[float, str]:
    """Encode a float for strict JSON (non-finite values become strings)."""
    v = float(v)
    if math.isfinite(v):
        return v
    return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")


def dec_float(v: Union[float, int, str, None]) -> float:
    """Inverse of :func:`enc_float`."""
    if v is None:
        return math.nan
    return float(v)


def bits_to_str(bits: BoolArray) -> List[str]:
    """Rows of a bit matrix as '0'/'1' strings."""
    b = np.atleast_2d(np.asarray(bits, dtype=bool))
    chars = np.where(b, "1", "0")
    return ["".join(row) for row in chars]


def str_to_bits(rows: Sequence[str]) -> BoolArray:
    """Inverse of :func:`bits_to_str`."""
    return np.array([[c == "1" for c in row] for row in rows], dtype=bool)


def bernoulli_entropy(p: ArrayLike) -> FloatArray:
    """Entropy in bits of independent Bernoulli variables, element-wise (``0 log 0 = 0``).

    Parameters
    ----------
    p : array_like
        Probabilities of a one.

    Returns
    -------
    numpy.ndarray
        ``-p log2 p - (1-p) log2 (1-p)``.
    """
    p = np.clip(np.asarray(p, dtype=float), 0.0, 1.0)
    q = 1.0 - p
    if p.size and p.min() > 0.0 and q.min() > 0.0:  # no 0 log 0 terms (the same values)
        return -(p * np.log2(p) + q * np.log2(q))
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -(np.where(p > 0, p * np.log2(p), 0.0) + np.where(q > 0, q * np.log2(q), 0.0))
    return h


# --------------------------------------------------------------------------------------------
# Encoding
# --------------------------------------------------------------------------------------------
class BinaryEncoding:
    """Fixed-point binary encoding of a box of real parameters.

    Parameter ``i`` occupies ``bits[i]`` consecutive bits, most significant first.  With the
    thesis decoding (``endpoint=False``) the integer code ``k`` maps to the fraction
    ``f = k / 2**bits`` (``P = 2.^((PREC-1):-1:0)/2^PREC``), so a parameter takes the values
    ``lo + (hi - lo) f`` in ``[lo, lo + (hi - lo)(1 - 2**-bits)]``; the upper bound itself is not
    reachable.  With ``endpoint=True``, ``f = k / (2**bits - 1)`` and both bounds are reachable.
    A log-scaled parameter is decoded linearly in ``log10`` between its bounds:
    ``10**(log10 lo + (log10 hi - log10 lo) f)``.

    Parameters
    ----------
    lower, upper : array_like
        Bounds per parameter (broadcast against each other); ``lower < upper``; positive where
        log-scaled.
    bits : int or sequence of int, default 22
        Bits per parameter (1..52), one value or one per parameter.
    log_scale : bool or sequence of bool, optional
        Log scaling, for all parameters or per parameter.  Default: none.
    gray : bool, default False
        Interpret each parameter's bits as a reflected Gray code.
    endpoint : bool, default False
        Whether the all-ones code maps to the upper bound (see above).
    """

    def __init__(
        self,
        lower: ArrayLike,
        upper: ArrayLike,
        bits: Union[int, Sequence[int]] = 22,
        log_scale: Union[None, bool, Sequence[bool]] = None,
        gray: bool = False,
        endpoint: bool = False,
    ) -> None:
        lo, hi = np.broadcast_arrays(
            np.atleast_1d(np.asarray(lower, dtype=float)),
            np.atleast_1d(np.asarray(upper, dtype=float)),
        )
        if lo.ndim != 1:
            raise ValueError(f"bounds must be scalars or 1-D, got shape {lo.shape}")
        n = lo.size
        if n == 0:
            raise ValueError("at least one parameter is needed")
        nb = np.broadcast_to(np.asarray(bits), (n,))
        if not np.all(np.equal(np.mod(nb, 1), 0)):
            raise ValueError(f"bits must be integers, got {bits!r}")
        nb = nb.astype(np.int64)
        if np.any(nb < 1) or np.any(nb > _MAX_BITS):
            raise ValueError(f"bits per parameter must lie in 1..{_MAX_BITS}, got {bits!r}")
        if log_scale is None:
            ls = np.zeros(n, dtype=bool)
        else:
            ls = np.broadcast_to(np.asarray(log_scale, dtype=bool), (n,)).copy()
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError("bounds must be finite")
        if np.any(lo >= hi):
            bad = np.flatnonzero(lo >= hi).tolist()
            raise ValueError(f"lower must be < upper; violated for parameters {bad}")
        if np.any(ls & (lo <= 0.0)):
            bad = np.flatnonzero(ls & (lo <= 0.0)).tolist()
            raise ValueError(f"log-scaled parameters need positive bounds; violated for {bad}")

        self._lower = lo.copy()
        self._upper = hi.copy()
        self._bits = nb.copy()
        self._log = ls
        self._gray = bool(gray)
        self._endpoint = bool(endpoint)

        total = int(nb.sum())
        self._offsets = np.concatenate([[0], np.cumsum(nb)]).astype(np.intp)
        self._segment = np.repeat(np.arange(n), nb)  # parameter index of every bit
        pos = np.arange(total) - self._offsets[self._segment]  # position inside the parameter
        self._shift = (nb[self._segment] - 1 - pos).astype(np.int64)  # significance of a bit
        self._starts = np.zeros(total, dtype=bool)
        self._starts[self._offsets[:-1]] = True
        weights = np.ldexp(1.0, self._shift)
        self._weight_matrix = np.zeros((total, n))
        self._weight_matrix[np.arange(total), self._segment] = weights
        self._levels = np.ldexp(1.0, nb)  # 2**bits
        self._denom = self._levels - 1.0 if self._endpoint else self._levels
        self._t_lo = np.where(ls, np.log10(np.where(ls, lo, 1.0)), lo)
        self._t_hi = np.where(ls, np.log10(np.where(ls, hi, 1.0)), hi)
        self._t_span = self._t_hi - self._t_lo

    # ---- properties -------------------------------------------------------------------------
    @property
    def n_params(self) -> int:
        """Number of real parameters."""
        return int(self._lower.size)

    @property
    def n_bits(self) -> int:
        """Total number of bits."""
        return int(self._offsets[-1])

    @property
    def lower(self) -> FloatArray:
        """Lower bounds (copy)."""
        return self._lower.copy()

    @property
    def upper(self) -> FloatArray:
        """Upper bounds (copy)."""
        return self._upper.copy()

    @property
    def bits(self) -> NDArray[np.int64]:
        """Bits per parameter (copy)."""
        return self._bits.copy()

    @property
    def log_scale(self) -> BoolArray:
        """Log-scaling flags (copy)."""
        return self._log.copy()

    @property
    def gray(self) -> bool:
        """Whether bits are Gray coded."""
        return self._gray

    @property
    def endpoint(self) -> bool:
        """Whether the all-ones code maps to the upper bound."""
        return self._endpoint

    @property
    def segment(self) -> NDArray[np.intp]:
        """Parameter index of every bit (copy)."""
        return self._segment.copy()

    @property
    def step(self) -> FloatArray:
        """Grid step per parameter, in the decoded space (log10 space for log parameters)."""
        return self._t_span / self._denom

    @property
    def grid_max(self) -> FloatArray:
        """Largest representable value per parameter (the all-ones code)."""
        return self._from_fraction(((self._levels - 1.0) / self._denom)[None, :])[0]

    # ---- conversions ------------------------------------------------------------------------
    def _as_bit_matrix(self, bits: ArrayLike) -> Tuple[NDArray[np.uint8], bool]:
        b = np.asarray(bits)
        single = b.ndim == 1
        b2 = np.atleast_2d(b)
        if b2.ndim != 2 or b2.shape[1] != self.n_bits:
            raise ValueError(f"expected bits of shape (pop, {self.n_bits}), got {b.shape}")
        if b2.dtype != np.bool_:
            if not np.all((b2 == 0) | (b2 == 1)):
                raise ValueError("bit matrices may contain only 0 and 1")
        return b2.astype(np.uint8), single

    def gray_to_binary(self, bits: ArrayLike) -> BoolArray:
        """Convert Gray-coded bits to plain binary, parameter by parameter.

        Parameters
        ----------
        bits : array_like of bool or {0, 1}, shape (pop, n_bits) or (n_bits,)

        Returns
        -------
        numpy.ndarray of bool, same shape
        """
        g, single = self._as_bit_matrix(bits)
        c = np.zeros((g.shape[0], g.shape[1] + 1), dtype=np.int64)
        np.cumsum(g, axis=1, out=c[:, 1:])
        out = ((c[:, 1:] - c[:, self._offsets[self._segment]]) & 1).astype(bool)
        return out[0] if single else out

    def binary_to_gray(self, bits: ArrayLike) -> BoolArray:
        """Convert plain binary bits to Gray code, parameter by parameter.

        Parameters
        ----------
        bits : array_like of bool or {0, 1}, shape (pop, n_bits) or (n_bits,)

        Returns
        -------
        numpy.ndarray of bool, same shape
        """
        b, single = self._as_bit_matrix(bits)
        prev = np.zeros_like(b)
        prev[:, 1:] = b[:, :-1]
        prev[:, self._starts] = 0
        out = (b ^ prev).astype(bool)
        return out[0] if single else out

    def integers(self, bits: ArrayLike) -> FloatArray:
        """Integer code of every parameter (as exact floats), after Gray decoding if enabled.

        Parameters
        ----------
        bits : array_like of bool or {0, 1}, shape (pop, n_bits) or (n_bits,)

        Returns
        -------
        numpy.ndarray, shape (pop, n_params) or (n_params,)
        """
        b, single = self._as_bit_matrix(bits)
        if self._gray:
            b = self.gray_to_binary(b).astype(np.uint8)
        k = b.astype(np.float64) @ self._weight_matrix
        return k[0] if single else k

    def _from_fraction(self, f: FloatArray) -> FloatArray:
        t = self._t_lo + self._t_span * f
        if self._log.any():
            t[:, self._log] = np.power(10.0, t[:, self._log])
        return t

    def decode(self, bits: ArrayLike) -> FloatArray:
        """Map bit strings to real parameters.

        Parameters
        ----------
        bits : array_like of bool or {0, 1}, shape (pop, n_bits) or (n_bits,)

        Returns
        -------
        numpy.ndarray, shape (pop, n_params) or (n_params,)
        """
        single = np.ndim(bits) == 1
        k = np.atleast_2d(self.integers(bits))
        x = self._from_fraction(k / self._denom)
        # Guard against rounding in 10**t: stay inside the box.
        x = np.clip(x, self._lower, self._upper)
        return x[0] if single else x

    def encode(self, x: ArrayLike) -> BoolArray:
        """Nearest code of real parameters (values outside the box are clipped).

        "Nearest" is measured linearly, or in ``log10`` for log-scaled parameters.

        Parameters
        ----------
        x : array_like, shape (pop, n_params) or (n_params,)

        Returns
        -------
        numpy.ndarray of bool, shape (pop, n_bits) or (n_bits,)
        """
        xa = np.asarray(x, dtype=float)
        single = xa.ndim == 1
        x2 = np.atleast_2d(xa)
        if x2.ndim != 2 or x2.shape[1] != self.n_params:
            raise ValueError(f"expected x of shape (pop, {self.n_params}), got {xa.shape}")
        if np.any(np.isnan(x2)):
            raise ValueError("cannot encode NaN parameters")
        x2 = np.clip(x2, self._lower, self._upper)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(self._log, np.log10(np.where(self._log, x2, 1.0)), x2)
        f = (t - self._t_lo) / self._t_span
        k = np.clip(np.rint(f * self._denom), 0.0, self._levels - 1.0).astype(np.int64)
        b = ((k[:, self._segment] >> self._shift) & 1).astype(bool)
        if self._gray:
            b = self.binary_to_gray(b)
        return b[0] if single else b

    def quantize(self, x: ArrayLike) -> FloatArray:
        """Nearest representable parameters, ``decode(encode(x))``."""
        return self.decode(self.encode(x))

    # ---- misc -------------------------------------------------------------------------------
    def replace(self, **changes: Any) -> "BinaryEncoding":
        """A copy with some constructor arguments changed (e.g. ``gray=True``)."""
        kw: Dict[str, Any] = dict(
            lower=self._lower, upper=self._upper, bits=self._bits, log_scale=self._log,
            gray=self._gray, endpoint=self._endpoint,
        )
        kw.update(changes)
        return BinaryEncoding(**kw)

    def to_dict(self) -> Dict[str, Any]:
        """JSON-compatible description (inverse: :meth:`from_dict`)."""
        return {
            "lower": self._lower.tolist(),
            "upper": self._upper.tolist(),
            "bits": self._bits.tolist(),
            "log_scale": self._log.tolist(),
            "gray": self._gray,
            "endpoint": self._endpoint,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "BinaryEncoding":
        """Rebuild an encoding from :meth:`to_dict` output."""
        return cls(d["lower"], d["upper"], d["bits"], d.get("log_scale"), d.get("gray", False),
                   d.get("endpoint", False))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, BinaryEncoding):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    def __repr__(self) -> str:
        return (f"BinaryEncoding(n_params={self.n_params}, bits={self._bits.tolist()}, "
                f"log_scale={self._log.tolist()}, gray={self._gray}, endpoint={self._endpoint})")


