/* Eigenvalues of a stack of small real matrices (a few to a few dozen states), for the batched
 * damping path of hinf_opt.  Per matrix: permutation isolating eigenvalues and diagonal scaling by
 * powers of two (as LAPACK's dgebal), Householder reduction of the active block to upper
 * Hessenberg form, Francis double-shift QR (Golub & Van Loan, Matrix Computations, Alg. 7.5.1
 * and 7.5.2) on the active window only: eigenvalues, no Schur vectors.
 *
 * A matrix whose QR iteration does not converge is reported with NaN eigenvalues; the caller
 * recomputes it with LAPACK. */
#include <math.h>
#include <string.h>
#include <float.h>

#include "eigvals.h"

#define H(i, j) h[(size_t)(i) * n + (j)]

static void swap_rc(double *h, int n, int a, int b)
{
    if (a == b) return;
    for (int j = 0; j < n; j++) { double t = H(a, j); H(a, j) = H(b, j); H(b, j) = t; }
    for (int i = 0; i < n; i++) { double t = H(i, a); H(i, a) = H(i, b); H(i, b) = t; }
}

/* isolate eigenvalues by permutations; the active block is [*plo, *phi] */
static void permute(double *h, int n, int *plo, int *phi)
{
    int lo = 0, hi = n - 1, found = 1;
    while (found && hi > 0) {  /* rows with zeros left and right of the diagonal -> bottom */
        found = 0;
        for (int j = hi; j >= 0; j--) {
            int zero = 1;
            for (int i = 0; i <= hi; i++)
                if (i != j && H(j, i) != 0.0) { zero = 0; break; }
            if (zero) { swap_rc(h, n, j, hi); hi--; found = 1; break; }
        }
    }
    found = 1;
    while (found && lo < hi) {  /* columns with zeros above and below the diagonal -> top */
        found = 0;
        for (int j = lo; j <= hi; j++) {
            int zero = 1;
            for (int i = lo; i <= hi; i++)
                if (i != j && H(i, j) != 0.0) { zero = 0; break; }
            if (zero) { swap_rc(h, n, j, lo); lo++; found = 1; break; }
        }
    }
    *plo = lo; *phi = hi;
}

static void scale(double *h, int n, int lo, int hi)
{
    int done = 0, sweeps = 0;
    while (!done && sweeps++ < 100) {
        done = 1;
        for (int i = lo; i <= hi; i++) {
            double c = 0.0, r = 0.0;
            for (int j = lo; j <= hi; j++) {
                if (j == i) continue;
                c += fabs(H(j, i));
                r += fabs(H(i, j));
            }
            if (c == 0.0 || r == 0.0) continue;
            double g = r / 2.0, f = 1.0, s = c + r;
            while (c < g) { f *= 2.0; c *= 4.0; }
            g = r * 2.0;
            while (c >= g) { f /= 2.0; c /= 4.0; }
            if ((c + r) / f < 0.95 * s) {
                done = 0;
                double gi = 1.0 / f;
                for (int j = lo; j <= hi; j++) H(i, j) *= gi;
                for (int j = lo; j <= hi; j++) H(j, i) *= f;
            }
        }
    }
}

/* v, t: scratch of n doubles each */
static void hessenberg(double *h, int n, int lo, int hi, double *v, double *t)
{
    for (int k = lo; k < hi - 1; k++) {
        int m = hi - k;  /* length of x = H(k+1..hi, k) */
        double sigma = 0.0, x0 = H(k + 1, k);
        for (int i = 1; i < m; i++) { v[i] = H(k + 1 + i, k); sigma += v[i] * v[i]; }
        if (sigma == 0.0) continue;
        double mu = sqrt(x0 * x0 + sigma);
        double v0 = x0 <= 0.0 ? x0 - mu : -sigma / (x0 + mu);
        double beta = 2.0 * v0 * v0 / (sigma + v0 * v0);
        v[0] = 1.0;
        for (int i = 1; i < m; i++) v[i] /= v0;
        /* left: rows k+1..hi, columns k..hi; t = beta v' H, accumulated row by row so that
         * the matrix is read along its rows (same sums, same order as column by column) */
        for (int j = k; j <= hi; j++) t[j] = 0.0;
        for (int i = 0; i < m; i++) {
            const double vi = v[i], *row = &H(k + 1 + i, 0);
            for (int j = k; j <= hi; j++) t[j] += vi * row[j];
        }
        for (int j = k; j <= hi; j++) t[j] *= beta;
        for (int i = 0; i < m; i++) {
            const double vi = v[i];
            double *row = &H(k + 1 + i, 0);
            for (int j = k; j <= hi; j++) row[j] -= t[j] * vi;
        }
        /* right: rows lo..hi, columns k+1..hi */
        for (int i = lo; i <= hi; i++) {
            double *row = &H(i, k + 1), s = 0.0;
            for (int j = 0; j < m; j++) s += row[j] * v[j];
            s *= beta;
            for (int j = 0; j < m; j++) row[j] -= s * v[j];
        }
        for (int i = k + 2; i <= hi; i++) H(i, k) = 0.0;
    }
}

/* reflector (I - beta v v') with v[0] = 1 mapping (x, y[, z]) to a multiple of e1 */
static double house(double *v, int len)
{
    double sigma = 0.0, x0 = v[0];
    for (int i = 1; i < len; i++) sigma += v[i] * v[i];
    if (sigma == 0.0) { v[0] = 1.0; return 0.0; }
    double mu = sqrt(x0 * x0 + sigma);
    double v0 = x0 <= 0.0 ? x0 - mu : -sigma / (x0 + mu);
    double beta = 2.0 * v0 * v0 / (sigma + v0 * v0);
    for (int i = 1; i < len; i++) v[i] /= v0;
    v[0] = 1.0;
    return beta;
}

static void francis_step(double *h, int n, int l, int nn, double s, double t)
{
    double x = H(l, l) * H(l, l) + H(l, l + 1) * H(l + 1, l) - s * H(l, l) + t;
    double y = H(l + 1, l) * (H(l, l) + H(l + 1, l + 1) - s);
    double z = H(l + 1, l) * H(l + 2, l + 1);
    double v[3];
    for (int k = l - 1; k <= nn - 3; k++) {
        v[0] = x; v[1] = y; v[2] = z;
        double beta = house(v, 3);
        int q = k > l ? k : l;
        if (beta != 0.0) {
            for (int j = q; j <= nn; j++) {
                double tau = beta * (H(k + 1, j) + v[1] * H(k + 2, j) + v[2] * H(k + 3, j));
                H(k + 1, j) -= tau;
                H(k + 2, j) -= tau * v[1];
                H(k + 3, j) -= tau * v[2];
            }
            int r = k + 4 < nn ? k + 4 : nn;
            for (int i = l; i <= r; i++) {
                double tau = beta * (H(i, k + 1) + H(i, k + 2) * v[1] + H(i, k + 3) * v[2]);
                H(i, k + 1) -= tau;
                H(i, k + 2) -= tau * v[1];
                H(i, k + 3) -= tau * v[2];
            }
        }
        if (k >= l) { H(k + 2, k) = 0.0; H(k + 3, k) = 0.0; }
        x = H(k + 2, k + 1);
        y = H(k + 3, k + 1);
        if (k < nn - 3) z = H(k + 4, k + 1);
    }
    v[0] = x; v[1] = y;
    double beta = house(v, 2);
    if (beta != 0.0) {
        for (int j = nn - 2; j <= nn; j++) {
            double tau = beta * (H(nn - 1, j) + v[1] * H(nn, j));
            H(nn - 1, j) -= tau;
            H(nn, j) -= tau * v[1];
        }
        for (int i = l; i <= nn; i++) {
            double tau = beta * (H(i, nn - 1) + H(i, nn) * v[1]);
            H(i, nn - 1) -= tau;
            H(i, nn) -= tau * v[1];
        }
    }
    H(nn, nn - 2) = 0.0;
}

static void eig2(double a, double b, double c, double d, double *wr, double *wi)
{
    double p = 0.5 * (a - d), w = b * c, q = p * p + w;
    if (q >= 0.0) {
        double z = p + copysign(sqrt(q), p);
        wr[0] = d + z;
        wr[1] = z != 0.0 ? d - w / z : d + z;
        wi[0] = wi[1] = 0.0;
    } else {
        double z = sqrt(-q);
        wr[0] = wr[1] = d + p;
        wi[0] = z;
        wi[1] = -z;
    }
}

/* returns 0 on success, 1 when the QR iteration did not converge */
static int eig_one(double *h, int n, double *wr, double *wi, double *scratch)
{
    int lo, hi;
    permute(h, n, &lo, &hi);
    for (int i = 0; i < lo; i++) { wr[i] = H(i, i); wi[i] = 0.0; }
    for (int i = hi + 1; i < n; i++) { wr[i] = H(i, i); wi[i] = 0.0; }
    if (hi < lo) return 0;
    scale(h, n, lo, hi);
    hessenberg(h, n, lo, hi, scratch, scratch + n);
    double norm = 0.0;
    for (int i = lo; i <= hi; i++)
        for (int j = (i > lo ? i - 1 : lo); j <= hi; j++) norm += fabs(H(i, j));
    /* iterations since the last deflation: at most 30 max(10, n) (as LAPACK's dlahqr); a
     * defective eigenvalue (a Jordan block, e.g. a double root of a companion matrix) converges
     * only linearly and may need more than a hundred */
    const int itmax = 30 * (n > 10 ? n : 10);
    int nn = hi, its = 0;
    while (nn >= lo) {
        int l;
        for (l = nn; l > lo; l--) {
            double s = fabs(H(l - 1, l - 1)) + fabs(H(l, l));
            if (s == 0.0) s = norm;
            if (fabs(H(l, l - 1)) <= DBL_EPSILON * s) { H(l, l - 1) = 0.0; break; }
        }
        if (l == nn) {
            wr[nn] = H(nn, nn); wi[nn] = 0.0; nn--; its = 0;
        } else if (l == nn - 1) {
            eig2(H(nn - 1, nn - 1), H(nn - 1, nn), H(nn, nn - 1), H(nn, nn), wr + nn - 1,
                 wi + nn - 1);
            nn -= 2; its = 0;
        } else {
            if (its >= itmax) return 1;
            double s, t;
            if (its > 0 && its % 10 == 0) {
                /* exceptional shifts, as dlahqr: from the bottom of the window at the 20th,
                 * 40th, ... iteration, from its top at the 10th, 30th, ... */
                double e, a;
                if (its % 20 == 0) {
                    e = fabs(H(nn, nn - 1)) + fabs(H(nn - 1, nn - 2));
                    a = H(nn, nn) + 0.75 * e;
                } else {
                    e = fabs(H(l + 1, l)) + fabs(H(l + 2, l + 1));
                    a = H(l, l) + 0.75 * e;
                }
                s = 2.0 * a;
                t = a * a + 0.4375 * e * e;
            } else {
                s = H(nn - 1, nn - 1) + H(nn, nn);
                t = H(nn - 1, nn - 1) * H(nn, nn) - H(nn - 1, nn) * H(nn, nn - 1);
            }
            francis_step(h, n, l, nn, s, t);
            its++;
        }
    }
    return 0;
}

ptrdiff_t hinf_eigvals(ptrdiff_t count, int n, const double *a, double *wr, double *wi,
                       double *work)
{
    ptrdiff_t failed = 0;
    const size_t nn = (size_t)n * n;
    for (ptrdiff_t m = 0; m < count; m++) {
        memcpy(work, a + (size_t)m * nn, sizeof(double) * nn);
        double *r = wr + (size_t)m * n, *im = wi + (size_t)m * n;
        int bad = 0;
        for (size_t i = 0; i < nn; i++) if (!isfinite(work[i])) { bad = 1; break; }
        if (!bad) bad = eig_one(work, n, r, im, work + nn);
        if (bad) {
            for (int i = 0; i < n; i++) { r[i] = NAN; im[i] = NAN; }
            failed++;
        }
    }
    return failed;
}
