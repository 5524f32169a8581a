"""The optional compiled eigenvalue kernel: the extension module ``_eigvals`` (built from
``_eigvals.c`` and ``eigvals.c`` when the package is installed, see setup.py); used through
hinf_opt.compile.native."""
