"""Plants and generalised plants: validated state-space matrices with signal names.

`Plant` is an LTI system ``x' = A x + B u, y = C x + D u`` whose states, inputs and outputs carry
names.  `GeneralizedPlant` partitions its inputs into exogenous inputs ``w`` and controls ``u``
and its outputs into performance outputs ``z`` and measurements ``y``::

    x' = A x + B1 w + B2 u
    z  = C1 x + D11 w + D12 u
    y  = C2 x + D21 w + D22 u

Controllers close ``u = K(s) y`` (positive feedback in this standard form; see `hinf_opt.cases`
for how the thesis' negative-feedback loops map onto it).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence

import numpy as np

from ..errors import ModelError, SignalError

__all__ = ["Plant", "GeneralizedPlant", "as_matrix", "signal_names"]


def as_matrix(value, name: str, *, source: str | None = None, shape=None) -> np.ndarray:
    """A finite real 2-D float array, or a `ModelError` naming ``name`` and the problem."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"not a numeric matrix ({exc})", source=source, field=name) from None
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    elif arr.ndim == 1:
        arr = arr.reshape(1, -1) if arr.size else arr.reshape(0, 0)
    if arr.ndim != 2:
        raise ModelError(f"must be 2-D, got {arr.ndim}-D", source=source, field=name)
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ModelError(
            f"contains NaN or Inf (first at row {bad[0] + 1}, column {bad[1] + 1})",
            source=source, field=name,
        )
    if shape is not None:
        want = tuple(s if s is not None else arr.shape[i] for i, s in enumerate(shape))
        if arr.size == 0 and 0 in want:
            arr = arr.reshape(want)
        if arr.shape != want:
            raise ModelError(f"has shape {arr.shape}, expected {want}", source=source, field=name)
    return arr


def _names(names, n: int, default: str, field_name: str, source) -> tuple[str, ...]:
    if names is None:
        return tuple(f"{default}{i + 1}" for i in range(n))
    names = tuple(str(s) for s in names)
    if len(names) != n:
        raise ModelError(f"has {len(names)} names for {n} signals", source=source, field=field_name)
    seen = set()
    for s in names:
        if not s:
            raise ModelError("contains an empty name", source=source, field=field_name)
        if s in seen:
            raise ModelError(f"duplicate signal name '{s}'", source=source, field=field_name)
        seen.add(s)
    return names


def signal_names(v, what: str) -> tuple[str, ...]:
    """One signal name or a list of them, as a tuple of distinct non-empty strings; a
    `ModelError` naming ``what`` otherwise."""
    if isinstance(v, str):
        v = (v,)
    try:
        v = tuple(v)
    except TypeError:
        raise ModelError(f"{what} must be a signal name or a list of names, got "
                         f"{type(v).__name__}") from None
    if not v or not all(isinstance(s, str) and s for s in v):
        raise ModelError(f"{what} must be one or more non-empty signal names, got {v!r}")
    if len(set(v)) != len(v):
        raise ModelError(f"{what} names a signal twice: {v}")
    return v


def _index(names: Sequence[str], wanted, kind: str, owner: str) -> list[int]:
    if isinstance(wanted, (str, int, np.integer)):
        wanted = [wanted]
    out = []
    for w in wanted:
        if isinstance(w, (int, np.integer)):
            if not 0 <= int(w) < len(names):
                raise SignalError(f"{owner}: {kind} index {w} out of range 0..{len(names) - 1}")
            out.append(int(w))
            continue
        try:
            out.append(names.index(w))
        except ValueError:
            raise SignalError(
                f"{owner}: unknown {kind} '{w}'; known {kind}s: {', '.join(names)}"
            ) from None
    return out


@dataclass(frozen=True, eq=False)
class Plant:
    """A validated LTI plant with named states, inputs and outputs."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    state_names: tuple[str, ...] = None
    input_names: tuple[str, ...] = None
    output_names: tuple[str, ...] = None
    name: str = ""
    source: str | None = field(default=None, repr=False)

    def __post_init__(self):
        src = self.source
        A = as_matrix(self.A, "A", source=src)
        if A.shape[0] != A.shape[1]:
            raise ModelError(f"must be square, got {A.shape[0]}x{A.shape[1]}", source=src, field="A")
        n = A.shape[0]
        B = as_matrix(self.B, "B", source=src, shape=(n, None))
        C = as_matrix(self.C, "C", source=src, shape=(None, n))
        D = as_matrix(self.D, "D", source=src, shape=(C.shape[0], B.shape[1]))
        set_ = object.__setattr__
        for k, v in dict(A=A, B=B, C=C, D=D).items():
            v.setflags(write=False)
            set_(self, k, v)
        set_(self, "state_names", _names(self.state_names, n, "x", "state_names", src))
        set_(self, "input_names", _names(self.input_names, B.shape[1], "u", "input_names", src))
        set_(self, "output_names", _names(self.output_names, C.shape[0], "y", "output_names", src))

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        return self.B.shape[1]

    @property
    def n_outputs(self) -> int:
        return self.C.shape[0]

    def input_index(self, names) -> list[int]:
        return _index(list(self.input_names), names, "input", self.name or "plant")

    def output_index(self, names) -> list[int]:
        return _index(list(self.output_names), names, "output", self.name or "plant")

    def poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.A)

    def frequency_response(self, omega) -> np.ndarray:
        """G(j omega) as an array of shape (len(omega), n_outputs, n_inputs)."""
        return freqresp(self.A, self.B, self.C, self.D, omega)

    def to_control(self):
        import control

        return control.ss(self.A, self.B, self.C, self.D, states=list(self.state_names),
                          inputs=list(self.input_names), outputs=list(self.output_names),
                          name=self.name or None)

    @classmethod
    def from_control(cls, sys, name: str = "") -> "Plant":
        """From a `control.StateSpace` (or anything `control.ss` accepts); keeps its signal names."""
        import control

        s = control.ss(sys)
        if not s.isctime():
            raise ModelError("only continuous-time systems are supported", field="dt")
        return cls(s.A, s.B, s.C, s.D, state_names=s.state_labels, input_names=s.input_labels,
                   output_names=s.output_labels, name=name or "")


@dataclass(frozen=True, eq=False)
class GeneralizedPlant:
    """A plant whose inputs are [w; u] and outputs [z; y], with names for each signal."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    n_w: int
    n_z: int
    state_names: tuple[str, ...] = None
    exogenous: tuple[str, ...] = None
    controls: tuple[str, ...] = None
    performance: tuple[str, ...] = None
    measurements: tuple[str, ...] = None
    name: str = ""
    source: str | None = field(default=None, repr=False)
    #: plant states whose closed-loop modes count in damping constraints (None = all); the
    #: others (e.g. weight states) must not feed the loop back
    damping_states: tuple[str, ...] | None = None

    def __post_init__(self):
        p = Plant(self.A, self.B, self.C, self.D, source=self.source)  # shape + finiteness checks
        src = self.source
        set_ = object.__setattr__
        for k in "ABCD":
            set_(self, k, getattr(p, k))
        if not 0 <= self.n_w <= p.n_inputs:
            raise ModelError(f"n_w={self.n_w} outside 0..{p.n_inputs}", source=src, field="n_w")
        if not 0 <= self.n_z <= p.n_outputs:
            raise ModelError(f"n_z={self.n_z} outside 0..{p.n_outputs}", source=src, field="n_z")
        n_u, n_y = p.n_inputs - self.n_w, p.n_outputs - self.n_z
        set_(self, "state_names", _names(self.state_names, p.n_states, "x", "state_names", src))
        set_(self, "exogenous", _names(self.exogenous, self.n_w, "w", "exogenous", src))
        set_(self, "controls", _names(self.controls, n_u, "u", "controls", src))
        set_(self, "performance", _names(self.performance, self.n_z, "z", "performance", src))
        set_(self, "measurements", _names(self.measurements, n_y, "y", "measurements", src))
        for a, b, fa in [(self.exogenous, self.controls, "controls"),
                         (self.performance, self.measurements, "measurements")]:
            dup = set(a) & set(b)
            if dup:
                raise ModelError(f"name(s) {sorted(dup)} used twice", source=src, field=fa)
        if self.damping_states is not None:
            keep = tuple(self.damping_states)
            unknown = [s for s in keep if s not in self.state_names]
            if unknown:
                raise ModelError(f"unknown state(s) {unknown}", source=src, field="damping_states")
            mask = np.isin(np.array(self.state_names), keep)
            if np.any(self.A[np.ix_(mask, ~mask)]) or np.any(self.C[self.n_z:][:, ~mask]):
                raise ModelError("states left out of the damping set feed the loop back (A or C2 "
                                 "couple them); their modes would be missed", source=src,
                                 field="damping_states")
            set_(self, "damping_states", keep)

    # ----- blocks ---------------------------------------------------------------------------
    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    @property
    def n_u(self) -> int:
        return self.B.shape[1] - self.n_w

    @property
    def n_y(self) -> int:
        return self.C.shape[0] - self.n_z

    B1 = property(lambda s: s.B[:, : s.n_w])
    B2 = property(lambda s: s.B[:, s.n_w:])
    C1 = property(lambda s: s.C[: s.n_z, :])
    C2 = property(lambda s: s.C[s.n_z:, :])
    D11 = property(lambda s: s.D[: s.n_z, : s.n_w])
    D12 = property(lambda s: s.D[: s.n_z, s.n_w:])
    D21 = property(lambda s: s.D[s.n_z:, : s.n_w])
    D22 = property(lambda s: s.D[s.n_z:, s.n_w:])

    @classmethod
    def from_blocks(cls, A, B1, B2, C1, C2, D11=None, D12=None, D21=None, D22=None, *,
                    exogenous=None, controls=None, performance=None, measurements=None,
                    state_names=None, name: str = "", source=None) -> "GeneralizedPlant":
        """Build from the nine blocks; missing D blocks are zero."""
        A = as_matrix(A, "A", source=source)
        n = A.shape[0]
        B1 = as_matrix(B1, "B1", source=source, shape=(n, None))
        B2 = as_matrix(B2, "B2", source=source, shape=(n, None))
        C1 = as_matrix(C1, "C1", source=source, shape=(None, n))
        C2 = as_matrix(C2, "C2", source=source, shape=(None, n))
        nw, nu, nz, ny = B1.shape[1], B2.shape[1], C1.shape[0], C2.shape[0]

        def blk(M, nm, r, c):
            return np.zeros((r, c)) if M is None else as_matrix(M, nm, source=source, shape=(r, c))

        D = np.block([[blk(D11, "D11", nz, nw), blk(D12, "D12", nz, nu)],
                      [blk(D21, "D21", ny, nw), blk(D22, "D22", ny, nu)]])
        return cls(A, np.hstack([B1, B2]), np.vstack([C1, C2]), D, nw, nz,
                   state_names=state_names, exogenous=exogenous, controls=controls,
                   performance=performance, measurements=measurements, name=name, source=source)

    def exogenous_index(self, names) -> list[int]:
        return _index(list(self.exogenous), names, "exogenous input", self.name or "plant")

    def control_index(self, names) -> list[int]:
        return _index(list(self.controls), names, "control input", self.name or "plant")

    def performance_index(self, names) -> list[int]:
        return _index(list(self.performance), names, "performance output", self.name or "plant")

    def measurement_index(self, names) -> list[int]:
        return _index(list(self.measurements), names, "measurement", self.name or "plant")

    def with_measurement(self, name: str, terms: Mapping[str, float] | str) -> "GeneralizedPlant":
        """A copy with one more measurement: a linear combination of existing measurements and
        exogenous inputs, e.g. ``{"e2": 1, "w1": 1, "w2": -1}`` or the string ``"e2 + w1 - w2"``.

        This is how the thesis' SMIB/3M9B scripts feed the PSS ``w1 - y2``: with e = w - y that
        is ``e2 - w2 + w1``.
        """
        if name in self.measurements or name in self.performance:
            raise SignalError(f"{self.name or 'plant'}: output name '{name}' already exists")
        if isinstance(terms, str):
            terms = parse_linear_combination(terms)
        c2 = np.zeros(self.n_states)
        d21 = np.zeros(self.n_w)
        d22 = np.zeros(self.n_u)
        for sig, coef in terms.items():
            if sig in self.measurements:
                i = self.measurements.index(sig)
                c2 = c2 + coef * self.C2[i]
                d21 = d21 + coef * self.D21[i]
                d22 = d22 + coef * self.D22[i]
            elif sig in self.exogenous:
                d21[self.exogenous.index(sig)] += coef
            else:
                raise SignalError(
                    f"{self.name or 'plant'}: measurement term '{sig}' is neither a measurement "
                    f"({', '.join(self.measurements)}) nor an exogenous input "
                    f"({', '.join(self.exogenous)})")
        C = np.vstack([self.C, c2])
        D = np.vstack([self.D, np.concatenate([d21, d22])])
        return GeneralizedPlant(self.A, self.B, C, D, self.n_w, self.n_z,
                                state_names=self.state_names, exogenous=self.exogenous,
                                controls=self.controls, performance=self.performance,
                                measurements=tuple(self.measurements) + (name,), name=self.name,
                                source=self.source, damping_states=self.damping_states)

    def frequency_response(self, omega) -> np.ndarray:
        """P(j omega), shape (len(omega), n_z + n_y, n_w + n_u)."""
        return freqresp(self.A, self.B, self.C, self.D, omega)

    @classmethod
    def from_control(cls, sys, *, exogenous, performance, name: str = "") -> "GeneralizedPlant":
        """From a python-control system whose inputs are [w; u] and outputs [z; y]:
        ``exogenous`` and ``performance`` are the names (or the numbers) of the leading inputs
        and outputs that are w and z; the rest are the controls and measurements, named as in
        ``sys``."""
        import control

        if not isinstance(sys, (control.StateSpace, control.TransferFunction)):
            raise ModelError(f"expected a python-control StateSpace or TransferFunction, got "
                             f"{type(sys).__name__}")
        s = control.ss(sys)
        if not s.isctime():
            raise ModelError("only continuous-time systems are supported", field="dt")
        ins, outs = list(s.input_labels), list(s.output_labels)

        def split(spec, labels, what):
            if isinstance(spec, (int, np.integer)) and not isinstance(spec, bool):
                k = int(spec)
                if not 0 <= k <= len(labels):
                    raise ModelError(f"{what}={k} outside 0..{len(labels)}")
                return k, None
            names = [spec] if isinstance(spec, str) else list(spec)
            if names != labels[:len(names)]:
                raise ModelError(f"{what} {names} must be the leading signals of the system "
                                 f"({labels}); reorder the system or give a count")
            return len(names), tuple(names)

        nw, wn = split(exogenous, ins, "exogenous")
        nz, zn = split(performance, outs, "performance")
        return cls(s.A, s.B, s.C, s.D, nw, nz, state_names=s.state_labels,
                   exogenous=wn or tuple(ins[:nw]), controls=tuple(ins[nw:]),
                   performance=zn or tuple(outs[:nz]), measurements=tuple(outs[nz:]),
                   name=name or "")

    def to_control(self):
        import control

        return control.ss(self.A, self.B, self.C, self.D, states=list(self.state_names),
                          inputs=list(self.exogenous) + list(self.controls),
                          outputs=list(self.performance) + list(self.measurements))


_TERM = re.compile(r"\s*([+-]?)\s*(?:(\d+(?:\.\d*)?(?:[eE][+-]?\d+)?)\s*\*?\s*)?([A-Za-z_][\w.]*)")


def parse_linear_combination(text: str) -> dict[str, float]:
    """Parse ``"e2 + w1 - 0.5*w2"`` into ``{"e2": 1.0, "w1": 1.0, "w2": -0.5}``."""
    out: dict[str, float] = {}
    pos, s = 0, text.strip()
    if not s:
        raise ModelError("empty signal expression")
    first = True
    while pos < len(s):
        m = _TERM.match(s, pos)
        if not m or (not first and not m.group(1)):
            raise ModelError(f"cannot parse signal expression '{text}' at position {pos}")
        sign = -1.0 if m.group(1) == "-" else 1.0
        coef = float(m.group(2)) if m.group(2) else 1.0
        out[m.group(3)] = out.get(m.group(3), 0.0) + sign * coef
        pos = m.end()
        while pos < len(s) and s[pos].isspace():
            pos += 1
        first = False
    return out


def freqresp(A, B, C, D, omega, *, chunk: int | None = None) -> np.ndarray:
    """C (j w I - A)^-1 B + D for every w (shape (len(omega), p, m)), by batched LU solves in
    chunks of ``chunk`` frequencies (default: 256, fewer for large n so that a chunk's matrices
    take at most about 64 MB; memory O(chunk n^2), not O(len(omega) n^2)).  Above 64 states
    one Schur form and triangular solves (`_freqresp_schur`), BLAS on one thread.

    A pole of A on the imaginary axis at a grid frequency makes the response infinite there:
    `ModelError` naming the frequency (move that grid point or the pole)."""
    omega = np.asarray(omega, dtype=float).ravel()
    n = A.shape[0]
    if n == 0:
        return np.broadcast_to(D.astype(complex), (omega.size,) + D.shape).copy()
    if chunk is None:
        chunk = int(max(1, min(256, 64e6 // (16 * n * n))))
    if n > SCHUR_MIN:
        from ..blas import blas_threads_limited

        with blas_threads_limited(1):
            return _freqresp_schur(A, B, C, D, omega)
    return _freqresp_chunks(A, B, C, D, omega, chunk)


SCHUR_MIN = 64  # above this many states the response goes through one Schur form


def _freqresp_schur(A, B, C, D, omega, *, budget: float = 64e6) -> np.ndarray:
    """Large n: the complex Schur form A = Z T Z^H once (O(n^3)), then per frequency a
    triangular solve (jw I - T) X = Z^H B by back substitution vectorised over frequencies
    (O(n^2) each, instead of an O(n^3) LU per frequency); memory in chunks of frequencies of at
    most ``budget`` bytes.  Backward stable like the LU route; agrees with it to rounding times
    the conditioning of jw I - A (tests/test_fused.py)."""
    import scipy.linalg

    n = A.shape[0]
    p, m = C.shape[0], B.shape[1]
    T, Z = scipy.linalg.schur(np.asarray(A, float), output="complex")
    Bt = Z.conj().T @ B
    Ct = C @ Z
    diag = np.diag(T)
    out = np.empty((omega.size, p, m), dtype=complex)
    step = int(max(1, budget // (16 * n * max(m, 1) * 2)))
    for k0 in range(0, omega.size, step):
        w = omega[k0:k0 + step]
        d = 1j * w[:, None] - diag[None, :]  # (F, n): the diagonal of jw I - T
        if np.any(d == 0):
            raise ModelError("the system has a pole on the imaginary axis at a grid frequency: "
                             "its frequency response is infinite there; remove that frequency "
                             "from the grid")
        X = np.empty((w.size, n, m), dtype=complex)
        for i in range(n - 1, -1, -1):  # (jw - T_ii) x_i = b_i + sum_{j > i} T_ij x_j
            r = np.broadcast_to(Bt[i], (w.size, m)).copy()
            if i < n - 1:
                r += np.einsum("j,fjm->fm", T[i, i + 1:], X[:, i + 1:, :])
            X[:, i, :] = r / d[:, i, None]
        out[k0:k0 + step] = Ct[None] @ X + D[None]
    if not np.all(np.isfinite(out)):
        raise ModelError("the frequency response is not finite on the grid (a pole on or "
                         "numerically at the imaginary axis)")
    return out


def _freqresp_chunks(A, B, C, D, omega, chunk):
    n = A.shape[0]
    p, m = C.shape[0], B.shape[1]
    out = np.empty((omega.size, p, m), dtype=complex)
    Bc = B.astype(complex)
    eye = np.eye(n)
    for k in range(0, omega.size, chunk):
        w = omega[k:k + chunk]
        M = 1j * w[:, None, None] * eye - A[None]
        try:
            X = np.linalg.solve(M, np.broadcast_to(Bc, (w.size,) + B.shape))
        except np.linalg.LinAlgError:
            bad = [float(wi) for wi in w if np.linalg.matrix_rank(1j * wi * eye - A) < n]
            raise ModelError(f"the system has a pole on the imaginary axis at a grid frequency "
                             f"({', '.join(f'{b:g}' for b in bad[:3])} rad/s): its frequency "
                             "response is infinite there; remove that frequency from the "
                             "grid") from None
        out[k:k + chunk] = C[None] @ X + D[None]
    if not np.all(np.isfinite(out)):
        raise ModelError("the frequency response is not finite on the grid (a pole on or "
                         "numerically at the imaginary axis)")
    return out


def block_diag(mats: Iterable[np.ndarray]) -> np.ndarray:
    mats = [np.atleast_2d(np.asarray(m, dtype=float)) if np.size(m) else np.zeros(np.shape(m) or (0, 0))
            for m in mats]
    r = sum(m.shape[0] for m in mats)
    c = sum(m.shape[1] for m in mats)
    out = np.zeros((r, c))
    i = j = 0
    for m in mats:
        out[i:i + m.shape[0], j:j + m.shape[1]] = m
        i += m.shape[0]
        j += m.shape[1]
    return out


def controller_ss(K) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C, D) of a numeric controller: a `control` system, a number, (num, den), a dict
    with num/den, or a 4-tuple of matrices."""
    import control

    if isinstance(K, (int, float, np.floating, np.integer)):
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[float(K)]])
    if isinstance(K, np.ndarray) and K.ndim == 2:
        return (np.zeros((0, 0)), np.zeros((0, K.shape[1])), np.zeros((K.shape[0], 0)),
                np.asarray(K, float))
    if isinstance(K, dict):
        if "num" in K:
            K = (K["num"], K["den"])
        elif "A" in K:
            K = (K["A"], K["B"], K["C"], K["D"])
        else:
            raise ModelError(f"controller dict needs num/den or A/B/C/D, got keys {list(K)}")
    if isinstance(K, (tuple, list)) and len(K) == 4:
        A, B, C, D = (np.atleast_2d(np.asarray(m, float)) for m in K)
        if A.size == 0:
            A = np.zeros((0, 0))
            B = np.zeros((0, D.shape[1]))
            C = np.zeros((D.shape[0], 0))
        return A, B, C, D
    if isinstance(K, (tuple, list)) and len(K) == 2:
        num = np.atleast_1d(np.asarray(K[0], float))
        den = np.atleast_1d(np.asarray(K[1], float))
        if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
            raise ModelError("controller coefficients contain NaN or Inf")
        K = control.tf(num, den)
    if isinstance(K, control.TransferFunction):
        if K.ninputs == 1 and K.noutputs == 1:
            num = np.trim_zeros(np.asarray(K.num[0][0], float), "f")
            den = np.trim_zeros(np.asarray(K.den[0][0], float), "f")
            return tf2ss(num, den)
        K = control.ss(K)
    if isinstance(K, control.StateSpace):
        return (np.asarray(K.A, float).reshape(K.nstates, K.nstates), np.asarray(K.B, float),
                np.asarray(K.C, float), np.asarray(K.D, float))
    raise ModelError(f"cannot read a controller from {type(K).__name__}")


def tf2ss(num, den):
    """Controllable canonical realisation of a proper SISO num/den (MATLAB tf2ss layout)."""
    num = np.atleast_1d(np.asarray(num, float))
    den = np.atleast_1d(np.asarray(den, float))
    den = np.trim_zeros(den, "f")
    if den.size == 0:
        raise ModelError("controller denominator is zero")
    num = np.trim_zeros(num, "f") if np.any(num) else np.zeros(1)
    if num.size > den.size:
        raise ModelError("controller is improper (numerator degree > denominator degree)")
    n = den.size - 1
    num = np.concatenate([np.zeros(den.size - num.size), num]) / den[0]
    den = den / den[0]
    D = np.array([[num[0]]])
    if n == 0:
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), D
    A = np.zeros((n, n))
    A[0, :] = -den[1:]
    A[1:, :-1] = np.eye(n - 1)
    B = np.zeros((n, 1))
    B[0, 0] = 1.0
    C = (num[1:] - num[0] * den[1:]).reshape(1, n)
    return A, B, C, D
