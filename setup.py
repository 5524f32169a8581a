"""The optional compiled eigenvalue kernel, hinf_opt._native._eigvals (everything else about the
package is in pyproject.toml).

The extension is built when the package is installed.  It is optional: without a working C
compiler (or with one that fails) the build warns and goes on, and hinf_opt uses numpy/LAPACK
instead (``hinf_opt.compile.native.status()`` says which).  This kernel is never compiled at run time;
the fused objective of large sampled problems is (`hinf_opt.compile.fused`, with the C compiler found
then, in a private temporary directory; the ``jit`` setting of ``hinf_opt.config`` turns it off).
"""

import sys
import warnings

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

KERNEL = "hinf_opt._native._eigvals"


class optional_build_ext(build_ext):
    """build_ext that turns a failed kernel build into a warning."""

    def run(self):
        try:
            super().run()
        except Exception as e:  # no compiler at all (e.g. MSVC missing): setup-time errors
            self._skip(e)

    def build_extension(self, ext):
        if self.compiler.compiler_type == "unix":
            # -fno-wrapv undoes the -fwrapv of Python's own CFLAGS: with it the kernel's int
            # index arithmetic cannot be optimised as well (measured: 15-20 % slower on the
            # 21-state 3M9B loops); the kernel has no signed overflow, so results are the same
            ext.extra_compile_args = ["-O3", "-fno-wrapv"]
        try:
            super().build_extension(ext)
        except Exception as e:  # CompileError, LinkError, a compiler that is `false`, ...
            self._skip(e)

    @staticmethod
    def _skip(e):
        msg = (f"WARNING: the optional compiled kernel {KERNEL} was not built "
               f"({type(e).__name__}: {e}); hinf_opt will use numpy/LAPACK for eigenvalues.")
        print(msg, file=sys.stderr)
        warnings.warn(msg, stacklevel=1)


setup(
    ext_modules=[Extension(KERNEL, sources=["hinf_opt/_native/_eigvals.c",
                                            "hinf_opt/_native/eigvals.c"],
                           depends=["hinf_opt/_native/eigvals.h"])],
    cmdclass={"build_ext": optional_build_ext},
)
