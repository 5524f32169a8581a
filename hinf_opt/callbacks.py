"""A base for the Jacobians of the package's CasADi Callbacks (objective rows, mode rows,
sigma-max): one place for what they share."""

from __future__ import annotations

import casadi as ca

__all__ = ["JacobianCallback"]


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
