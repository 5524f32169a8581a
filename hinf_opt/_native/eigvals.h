/* The eigenvalue kernel of hinf_opt (eigvals.c), called by the extension module _eigvals.c. */
#ifndef HINF_EIGVALS_H
#define HINF_EIGVALS_H

#include <stddef.h>

/* Eigenvalues of `count` real n x n matrices, row-major and contiguous in `a`, into wr, wi
 * (count x n each; the order within a matrix is unspecified, complex pairs are adjacent and
 * exactly conjugate).  `work` holds n * n + 2 * n doubles; `a` is not modified.  A matrix with
 * a non-finite entry, or whose QR iteration does not converge, gets NaN eigenvalues.
 * Returns the number of such matrices.  Touches no global state: calls may run concurrently
 * with distinct wr, wi and work. */
ptrdiff_t hinf_eigvals(ptrdiff_t count, int n, const double *a, double *wr, double *wi,
                       double *work);

#endif
