"""A base for the Jacobians of the package's CasADi Callbacks (objective rows, mode rows,
sigma-max): one place for what they share; and cheap numpy <-> CasADi calls for the hot loops
(`BufferedFunction`, `dm_vector`)."""

from __future__ import annotations

import threading

import casadi as ca
import numpy as np

__all__ = ["JacobianCallback", "BufferedFunction", "dm_vector"]


class JacobianCallback(ca.Callback):
    """The Jacobian of a parent CasADi Callback with one input and one output: inputs (the
    parent's input, its nominal output), one output, dense unless `get_sparsity_out` says
    otherwise.  ``fd_h``: the step of CasADi's central differences for second derivatives
    (None: none).  Subclasses set up their own attributes in `_setup` (called before
    ``construct``, which reads the sparsities) and write ``eval``."""

    def __init__(self, name, parent, fd_h: float | None = None):
        ca.Callback.__init__(self)
        self.parent = parent
        self._setup()
        opts = {"enable_fd": fd_h is not None}
        if fd_h is not None:
            opts.update({"fd_method": "central", "fd_options": {"h": fd_h}})
        self.construct(name, opts)

    def _setup(self):
        pass

    def get_n_in(self):
        return 2

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return self.parent.get_sparsity_in(0) if i == 0 else self.parent.get_sparsity_out(0)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.parent.get_sparsity_out(0).numel(),
                                 self.parent.get_sparsity_in(0).numel())


def dm_vector(x) -> np.ndarray:
    """A CasADi DM (or anything numpy takes) as a flat float array, column-major as CasADi
    stores it: a dense DM through ``nonzeros()`` (a fifth of ``numpy.asarray``'s cost on the
    short vectors IPOPT's callbacks get; the same values)."""
    if isinstance(x, ca.DM) and x.is_dense():
        return np.array(x.nonzeros(), dtype=float)
    return np.asarray(x, dtype=float).ravel(order="F")


class BufferedFunction:
    """``F(x)`` of a CasADi function with one dense input, as dense numpy arrays of F's output
    shapes (one array, or a tuple for several outputs), evaluated through CasADi function
    buffers (no DM conversion of the argument or the results): the same values as
    ``numpy.asarray(F(x))``.  A buffer per thread.  ``x``: a float array with F's input
    entries in column-major order (e.g. a 1-D vector)."""

    def __init__(self, F: ca.Function):
        if F.n_in() != 1 or not F.sparsity_in(0).is_dense():
            raise ValueError(f"{F.name()}: a buffered function needs one dense input")
        self.F = F
        self.n_in = F.numel_in(0)
        self.outs = []
        for i in range(F.n_out()):
            sp = F.sparsity_out(i)
            rc = None if sp.is_dense() else tuple(np.asarray(v, np.intp)
                                                  for v in sp.get_triplet())
            self.outs.append(((F.size1_out(i), F.size2_out(i)), sp.nnz(), rc))
        self._local = threading.local()

    def __call__(self, x):
        loc = self._local
        if not hasattr(loc, "buf"):
            loc.buf, loc.call = self.F.buffer()
        X = np.ascontiguousarray(x, dtype=float).reshape(-1)
        if X.size != self.n_in:
            raise ValueError(f"{self.F.name()}: {X.size} input entries, expected {self.n_in}")
        loc.buf.set_arg(0, memoryview(X))
        res = []
        for i, (shape, nnz, rc) in enumerate(self.outs):
            # dense: CasADi's column-major output is the transposed row-major array
            r = np.empty(shape[::-1] if rc is None else nnz)
            loc.buf.set_res(i, memoryview(r.reshape(-1)))
            res.append(r)
        loc.call()
        for i, (shape, nnz, rc) in enumerate(self.outs):
            if rc is None:
                res[i] = res[i].T
            else:
                out = np.zeros(shape)
                out[rc] = res[i]
                res[i] = out
        return res[0] if len(res) == 1 else tuple(res)
