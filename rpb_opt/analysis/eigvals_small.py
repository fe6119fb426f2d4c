"""Eigenvalues of many small real matrices in one compiled call, and of the affine family
``A0 + A1/V`` of a speed-dependent state matrix.

The algorithm is LAPACK's for a real matrix without vectors (``dgeev`` with ``dgebal``,
``dgehd2`` and ``dlahqr``): balancing (permutations that isolate eigenvalues, then
power-of-2 scalings of rows and columns, with the diagonal left out of the norms as in
EISPACK ``balanc``), Householder reduction to Hessenberg form, and Francis double-shift QR
on the active window only, with the deflation criterion of Ahues and Tisseur (LAWN 122),
exceptional shifts every 10 iterations without deflation, and the 2 x 2 standardisation of
``dlanv2`` for each converged pair. It is C compiled for the matrix size (a compile-time
constant: the loops have fixed bounds), kept in the cache of
:func:`rpb_opt.analysis.timesim.build_library`, and runs the whole batch without Python
between matrices. A matrix whose QR iteration does not converge within ``30 max(10, n)``
iterations, or that is not finite, is solved by ``numpy.linalg.eigvals`` (LAPACK
``dgeev``); so is everything without a C compiler or beyond :data:`MAX_STATES`.

For ``A(V) = A0 + A1/V`` with ``A1`` diagonal (the creep damping of the wheelsets in the
bogie) the off-diagonal part does not depend on ``V``, so neither do the balancing's
permutations and scalings: they are computed once per system (:class:`AffineEigenvalues`)
and applied at every speed, exactly (a permutation and powers of 2), the same numbers as
balancing each matrix.
"""

from __future__ import annotations

import ctypes
from functools import cache

import numpy as np
import scipy.linalg

from rpb_opt.analysis.timesim import build_library

__all__ = ["AffineEigenvalues", "eigvals", "compiled_available", "MAX_STATES", "COMPILED"]

MAX_STATES = 64  # stack arrays of n^2 doubles per matrix; beyond, numpy
COMPILED = True  # False: every solver built without ``compiled=`` uses LAPACK (numpy)
# without -ffp-contract: no fused multiply-adds, the same numbers with and without -march
_FLAGS = ["-O3", "-fPIC", "-shared", "-std=c99", "-ffp-contract=off", "-fno-math-errno"]

_SOURCE = r"""
#include <math.h>
#include <string.h>
#include <float.h>

#define IDX(i, j) ((i) * N + (j))
#define RADIX 2.0
#define MAX2(a, b) ((a) > (b) ? (a) : (b))
#define MIN2(a, b) ((a) < (b) ? (a) : (b))

/* sqrt(a^2 + b^2 + c^2) without overflow or harmful underflow: the plain sum where safe */
static inline double norm3(double a, double b, double c)
{
    double ss = a * a + b * b + c * c;
    if (ss > 1e-290 && ss < 1e290) return sqrt(ss);
    double m = MAX2(fabs(a), MAX2(fabs(b), fabs(c)));
    if (m == 0.0 || !isfinite(m)) return m;
    a /= m; b /= m; c /= m;
    return m * sqrt(a * a + b * b + c * c);
}

typedef struct {
    int lo, hi, nswap;
    int swap_a[N], swap_b[N];
    double scale[N];
} plan_t;

static void swap_full(double *A, int a, int b)
{
    for (int r = 0; r < N; r++) {
        double t = A[IDX(r, a)];
        A[IDX(r, a)] = A[IDX(r, b)];
        A[IDX(r, b)] = t;
    }
    for (int c = 0; c < N; c++) {
        double t = A[IDX(a, c)];
        A[IDX(a, c)] = A[IDX(b, c)];
        A[IDX(b, c)] = t;
    }
}

/* balancing of A (LAPACK dgebal, job 'B', with the diagonal left out of the norms as in
   EISPACK balanc): the permutations that isolate eigenvalues, then power-of-2 scalings
   that equalise row and column norms. A is overwritten by the balanced matrix. */
static int balance_plan(double *A, plan_t *p)
{
    int k = 0, l = N - 1, noconv = 1;
    p->nswap = 0;
    while (noconv && l > 0) {
        noconv = 0;
        for (int i = l; i >= 0; i--) {
            int can = 1;
            for (int j = 0; j <= l; j++)
                if (j != i && A[IDX(i, j)] != 0.0) { can = 0; break; }
            if (can) {
                if (i != l) {
                    swap_full(A, i, l);
                    p->swap_a[p->nswap] = i;
                    p->swap_b[p->nswap++] = l;
                }
                l--;
                noconv = 1;
                break;
            }
        }
    }
    noconv = 1;
    while (noconv && k < l) {
        noconv = 0;
        for (int j = k; j <= l; j++) {
            int can = 1;
            for (int i = k; i <= l; i++)
                if (i != j && A[IDX(i, j)] != 0.0) { can = 0; break; }
            if (can) {
                if (j != k) {
                    swap_full(A, j, k);
                    p->swap_a[p->nswap] = j;
                    p->swap_b[p->nswap++] = k;
                }
                k++;
                noconv = 1;
                break;
            }
        }
    }
    p->lo = k; p->hi = l;
    for (int i = 0; i < N; i++) p->scale[i] = 1.0;
    const double sfmin1 = DBL_MIN / (DBL_EPSILON * 0.5 * RADIX), sfmax1 = 1.0 / sfmin1;
    const double sfmin2 = sfmin1 * RADIX, sfmax2 = 1.0 / sfmin2;
    noconv = k < l;
    while (noconv) {
        noconv = 0;
        for (int i = k; i <= l; i++) {
            double c = 0.0, r = 0.0, ca = 0.0, ra = 0.0;
            for (int j = k; j <= l; j++) {
                if (j == i) continue;
                double x = A[IDX(j, i)], y = A[IDX(i, j)];
                c += x * x; r += y * y;
                ca = MAX2(ca, fabs(x)); ra = MAX2(ra, fabs(y));
            }
            c = sqrt(c); r = sqrt(r);
            if (c == 0.0 || r == 0.0) continue;
            if (!isfinite(c + r)) return -1;
            double g = r / RADIX, f = 1.0, s = c + r;
            while (c < g && MAX2(f, MAX2(c, ca)) < sfmax2 && MIN2(r, MIN2(g, ra)) > sfmin2) {
                f *= RADIX; c *= RADIX; ca *= RADIX; r /= RADIX; g /= RADIX; ra /= RADIX;
            }
            g = c / RADIX;
            while (g >= r && MAX2(r, ra) < sfmax2 && MIN2(MIN2(f, c), MIN2(g, ca)) > sfmin2) {
                f /= RADIX; c /= RADIX; g /= RADIX; ca /= RADIX; r *= RADIX; ra *= RADIX;
            }
            if (c + r >= 0.95 * s) continue;
            if (f < 1.0 && p->scale[i] < 1.0 && f * p->scale[i] <= sfmin1) continue;
            if (f > 1.0 && p->scale[i] > 1.0 && p->scale[i] >= sfmax1 / f) continue;
            g = 1.0 / f;
            p->scale[i] *= f;
            noconv = 1;
            for (int j = 0; j < N; j++) A[IDX(i, j)] *= g;
            for (int j = 0; j < N; j++) A[IDX(j, i)] *= f;
        }
    }
    return 0;
}

/* the same similarity applied to another matrix with the same off-diagonal part */
static void balance_apply(double *A, const plan_t *p)
{
    for (int s = 0; s < p->nswap; s++) swap_full(A, p->swap_a[s], p->swap_b[s]);
    for (int i = 0; i < N; i++) {
        double g = 1.0 / p->scale[i];
        for (int j = 0; j < N; j++) A[IDX(i, j)] *= g * p->scale[j];
    }
}

static void hessenberg(double *A, int lo, int hi)
{
    double v[N], w[N];
    for (int i = lo; i <= hi - 2; i++) {
        int m = hi - i; /* length of the reflector */
        double alpha = A[IDX(i + 1, i)], ss = 0.0, mx = 0.0;
        for (int j = 1; j < m; j++) {
            double x = A[IDX(i + 1 + j, i)];
            ss += x * x;
            mx = MAX2(mx, fabs(x));
        }
        if (mx == 0.0) continue;
        double xn = (ss > 1e-290 && ss < 1e290) ? sqrt(ss) : 0.0;
        if (xn == 0.0) { /* rescaled sum where the plain one would under- or overflow */
            ss = 0.0;
            for (int j = 1; j < m; j++) { double x = A[IDX(i + 1 + j, i)] / mx; ss += x * x; }
            xn = mx * sqrt(ss);
        }
        double beta = -copysign(norm3(alpha, xn, 0.0), alpha);
        double tau = (beta - alpha) / beta, sc = 1.0 / (alpha - beta);
        v[0] = 1.0;
        for (int j = 1; j < m; j++) {
            v[j] = A[IDX(i + 1 + j, i)] * sc;
            A[IDX(i + 1 + j, i)] = 0.0;
        }
        A[IDX(i + 1, i)] = beta;
        /* from the right: rows lo..hi, columns i+1..hi */
        for (int r = lo; r <= hi; r++) {
            double s = 0.0;
            for (int j = 0; j < m; j++) s += A[IDX(r, i + 1 + j)] * v[j];
            s *= tau;
            for (int j = 0; j < m; j++) A[IDX(r, i + 1 + j)] -= s * v[j];
        }
        /* from the left: rows i+1..hi, columns i+1..hi */
        for (int c = i + 1; c <= hi; c++) w[c] = 0.0;
        for (int j = 0; j < m; j++) {
            double vj = v[j];
            for (int c = i + 1; c <= hi; c++) w[c] += vj * A[IDX(i + 1 + j, c)];
        }
        for (int j = 0; j < m; j++) {
            double tv = tau * v[j];
            for (int c = i + 1; c <= hi; c++) A[IDX(i + 1 + j, c)] -= tv * w[c];
        }
    }
}

static void lanv2(double a, double b, double c, double d, double *rt1r, double *rt1i,
                  double *rt2r, double *rt2i)
{
    const double eps = DBL_EPSILON * 0.5;
    if (c == 0.0) {
    } else if (b == 0.0) {
        double t = d; d = a; a = t; b = -c; c = 0.0;
    } else if (a - d == 0.0 && copysign(1.0, b) != copysign(1.0, c)) {
    } else {
        double temp = a - d, p = 0.5 * temp;
        double bcmax = MAX2(fabs(b), fabs(c));
        double bcmis = MIN2(fabs(b), fabs(c)) * copysign(1.0, b) * copysign(1.0, c);
        double scale = MAX2(fabs(p), bcmax);
        double z = (p / scale) * p + (bcmax / scale) * bcmis;
        if (z >= 4.0 * eps) {
            z = p + copysign(sqrt(scale) * sqrt(z), p);
            a = d + z;
            d = d - (bcmax / z) * bcmis;
            b = b - c; c = 0.0;
        } else {
            double sigma = b + c, tau = norm3(sigma, temp, 0.0);
            double cs = sqrt(0.5 * (1.0 + fabs(sigma) / tau));
            double sn = -(p / (tau * cs)) * copysign(1.0, sigma);
            double aa = a * cs + b * sn, bb = -a * sn + b * cs;
            double cc = c * cs + d * sn, dd = -c * sn + d * cs;
            a = aa * cs + cc * sn; b = bb * cs + dd * sn;
            c = -aa * sn + cc * cs; d = -bb * sn + dd * cs;
            temp = 0.5 * (a + d); a = temp; d = temp;
            if (c != 0.0) {
                if (b != 0.0) {
                    if (copysign(1.0, b) == copysign(1.0, c)) {
                        double sab = sqrt(fabs(b)), sac = sqrt(fabs(c));
                        p = copysign(sab * sac, c);
                        a = temp + p; d = temp - p;
                        b = b - c; c = 0.0;
                    }
                } else {
                    b = -c; c = 0.0;
                }
            }
        }
    }
    *rt1r = a; *rt2r = d;
    if (c == 0.0) { *rt1i = 0.0; *rt2i = 0.0; }
    else { *rt1i = sqrt(fabs(b)) * sqrt(fabs(c)); *rt2i = -*rt1i; }
}

#ifndef RPB_QR_SWEEPS
#define RPB_QR_SWEEPS 30 /* dlahqr's iteration limit: 30 max(10, n) (the tests build less) */
#endif
/* eigenvalues of the Hessenberg window lo..hi (Francis double shift, eigenvalues only) */
static int hqr(double *H, int lo, int hi, double *wr, double *wi)
{
    const double ulp = DBL_EPSILON, safmin = DBL_MIN;
    const int nh = hi - lo + 1;
    const double smlnum = safmin * ((double)nh / ulp);
    const int itmax = RPB_QR_SWEEPS * (nh > 10 ? nh : 10), kexsh = 10;
    if (lo == hi) { wr[lo] = H[IDX(lo, lo)]; wi[lo] = 0.0; return 0; }
    for (int j = lo; j <= hi - 3; j++) { H[IDX(j + 2, j)] = 0.0; H[IDX(j + 3, j)] = 0.0; }
    if (lo <= hi - 2) H[IDX(hi, hi - 2)] = 0.0;
    int kdefl = 0, i = hi;
    while (i >= lo) {
        int l = lo, its, converged = 0;
        for (its = 0; its <= itmax; its++) {
            int k;
            for (k = i; k > l; k--) {
                double hkk1 = fabs(H[IDX(k, k - 1)]);
                if (hkk1 <= smlnum) break;
                double tst = fabs(H[IDX(k - 1, k - 1)]) + fabs(H[IDX(k, k)]);
                if (tst == 0.0) {
                    if (k - 2 >= lo) tst += fabs(H[IDX(k - 1, k - 2)]);
                    if (k + 1 <= hi) tst += fabs(H[IDX(k + 1, k)]);
                }
                if (hkk1 <= ulp * tst) {
                    double hk1k = fabs(H[IDX(k - 1, k)]);
                    double ab = MAX2(hkk1, hk1k), ba = MIN2(hkk1, hk1k);
                    double dd = fabs(H[IDX(k - 1, k - 1)] - H[IDX(k, k)]), hkk = fabs(H[IDX(k, k)]);
                    double aa = MAX2(hkk, dd), bb = MIN2(hkk, dd);
                    double s = aa + ab;
                    if (ba * (ab / s) <= MAX2(smlnum, ulp * (bb * (aa / s)))) break;
                }
            }
            l = k;
            if (l > lo) H[IDX(l, l - 1)] = 0.0;
            if (l >= i - 1) { converged = 1; break; }
            kdefl++;
            const int i1 = l, i2 = i;
            double h11, h12, h21, h22, s;
            if (kdefl % (2 * kexsh) == 0) {
                s = fabs(H[IDX(i, i - 1)]) + fabs(H[IDX(i - 1, i - 2)]);
                h11 = 0.75 * s + H[IDX(i, i)]; h12 = -0.4375 * s; h21 = s; h22 = h11;
            } else if (kdefl % kexsh == 0) {
                s = fabs(H[IDX(l + 1, l)]) + fabs(H[IDX(l + 2, l + 1)]);
                h11 = 0.75 * s + H[IDX(l, l)]; h12 = -0.4375 * s; h21 = s; h22 = h11;
            } else {
                h11 = H[IDX(i - 1, i - 1)]; h21 = H[IDX(i, i - 1)];
                h12 = H[IDX(i - 1, i)]; h22 = H[IDX(i, i)];
            }
            double rt1r, rt1i, rt2r, rt2i;
            s = fabs(h11) + fabs(h12) + fabs(h21) + fabs(h22);
            if (s == 0.0) {
                rt1r = rt1i = rt2r = rt2i = 0.0;
            } else {
                h11 /= s; h21 /= s; h12 /= s; h22 /= s;
                double tr = (h11 + h22) / 2.0;
                double det = (h11 - tr) * (h22 - tr) - h12 * h21;
                double rtdisc = sqrt(fabs(det));
                if (det >= 0.0) {
                    rt1r = tr * s; rt2r = rt1r; rt1i = rtdisc * s; rt2i = -rt1i;
                } else {
                    rt1r = tr + rtdisc; rt2r = tr - rtdisc;
                    if (fabs(rt1r - h22) <= fabs(rt2r - h22)) { rt1r *= s; rt2r = rt1r; }
                    else { rt2r *= s; rt1r = rt2r; }
                    rt1i = rt2i = 0.0;
                }
            }
            int m;
            double v[3] = {0.0, 0.0, 0.0};
            for (m = i - 2; m >= l; m--) {
                /* first column of (H - rt1)(H - rt2) at row m, scaled by 1/s against
                   overflow (one reciprocal: the test below and the reflector built from
                   it do not depend on its scale) */
                double h21s = H[IDX(m + 1, m)];
                s = fabs(H[IDX(m, m)] - rt2r) + fabs(rt2i) + fabs(h21s);
                const double is = 1.0 / s;
                h21s *= is;
                v[0] = h21s * H[IDX(m, m + 1)]
                       + (H[IDX(m, m)] - rt1r) * ((H[IDX(m, m)] - rt2r) * is)
                       - rt1i * (rt2i * is);
                v[1] = h21s * (H[IDX(m, m)] + H[IDX(m + 1, m + 1)] - rt1r - rt2r);
                v[2] = h21s * H[IDX(m + 2, m + 1)];
                if (m == l) break;
                double h00 = fabs(H[IDX(m, m - 1)]) * (fabs(v[1]) + fabs(v[2]));
                double h01 = ulp * fabs(v[0])
                             * (fabs(H[IDX(m - 1, m - 1)]) + fabs(H[IDX(m, m)])
                                + fabs(H[IDX(m + 1, m + 1)]));
                if (h00 <= h01) break;
            }
            for (k = m; k <= i - 1; k++) {
                int nr = (i - k + 1 < 3) ? i - k + 1 : 3;
                if (k > m) {
                    v[0] = H[IDX(k, k - 1)]; v[1] = H[IDX(k + 1, k - 1)];
                    if (nr == 3) v[2] = H[IDX(k + 2, k - 1)];
                }
                /* reflector of order nr from v (dlarfg) */
                double alpha = v[0], t1;
                if (v[1] == 0.0 && (nr == 2 || v[2] == 0.0)) {
                    t1 = 0.0;
                } else {
                    double beta = -copysign(norm3(alpha, v[1], nr == 3 ? v[2] : 0.0), alpha);
                    t1 = (beta - alpha) / beta;
                    double sc = 1.0 / (alpha - beta);
                    v[1] *= sc; if (nr == 3) v[2] *= sc;
                    alpha = beta;
                }
                v[0] = alpha;
                if (k > m) {
                    H[IDX(k, k - 1)] = v[0]; H[IDX(k + 1, k - 1)] = 0.0;
                    if (k < i - 1) H[IDX(k + 2, k - 1)] = 0.0;
                } else if (m > l) {
                    H[IDX(k, k - 1)] *= (1.0 - t1);
                }
                double v2 = v[1], t2 = t1 * v2;
                if (nr == 3) {
                    double v3 = v[2], t3 = t1 * v3;
                    for (int j = k; j <= i2; j++) {
                        double sum = H[IDX(k, j)] + v2 * H[IDX(k + 1, j)] + v3 * H[IDX(k + 2, j)];
                        H[IDX(k, j)] -= sum * t1;
                        H[IDX(k + 1, j)] -= sum * t2;
                        H[IDX(k + 2, j)] -= sum * t3;
                    }
                    int jmax = (k + 3 < i) ? k + 3 : i;
                    for (int j = i1; j <= jmax; j++) {
                        double sum = H[IDX(j, k)] + v2 * H[IDX(j, k + 1)] + v3 * H[IDX(j, k + 2)];
                        H[IDX(j, k)] -= sum * t1;
                        H[IDX(j, k + 1)] -= sum * t2;
                        H[IDX(j, k + 2)] -= sum * t3;
                    }
                } else if (nr == 2) {
                    for (int j = k; j <= i2; j++) {
                        double sum = H[IDX(k, j)] + v2 * H[IDX(k + 1, j)];
                        H[IDX(k, j)] -= sum * t1; H[IDX(k + 1, j)] -= sum * t2;
                    }
                    for (int j = i1; j <= i; j++) {
                        double sum = H[IDX(j, k)] + v2 * H[IDX(j, k + 1)];
                        H[IDX(j, k)] -= sum * t1; H[IDX(j, k + 1)] -= sum * t2;
                    }
                }
            }
        }
        if (!converged) return i + 1;
        if (l == i) {
            wr[i] = H[IDX(i, i)]; wi[i] = 0.0;
        } else {
            lanv2(H[IDX(i - 1, i - 1)], H[IDX(i - 1, i)], H[IDX(i, i - 1)], H[IDX(i, i)],
                  &wr[i - 1], &wi[i - 1], &wr[i], &wi[i]);
        }
        kdefl = 0;
        i = l - 1;
    }
    return 0;
}

/* eigenvalues of the balanced matrix A (overwritten), w as (re, im) pairs */
static int eig_balanced(double *A, const plan_t *p, double *w)
{
    double wr[N], wi[N];
    for (int j = 0; j < N; j++) { wr[j] = A[IDX(j, j)]; wi[j] = 0.0; }
    hessenberg(A, p->lo, p->hi);
    int info = p->lo <= p->hi ? hqr(A, p->lo, p->hi, wr, wi) : 0;
    for (int j = 0; j < N; j++) { w[2 * j] = wr[j]; w[2 * j + 1] = wi[j]; }
    return info;
}

static int all_finite(const double *A)
{
    double s = 0.0;
    for (int j = 0; j < N * N; j++) s += A[j] * 0.0; /* NaN for any inf or NaN */
    return s == 0.0;
}

/* eigenvalues of count matrices A[k] (row-major N x N) into w[k] (complex); info[k] != 0:
   no convergence, or a matrix that is not finite */
void eigvals_batch(long count, const double *A, double *w, int *info)
{
    double H[N * N];
    plan_t p;
    for (long k = 0; k < count; k++) {
        memcpy(H, A + k * N * N, sizeof H);
        info[k] = all_finite(H) ? balance_plan(H, &p) : -1;
        if (info[k] == 0) info[k] = eig_balanced(H, &p, w + 2 * N * k);
    }
}

long plan_bytes(void) { return (long)sizeof(plan_t); }

/* q = a / b for complex a, b (Smith's algorithm: no overflow of |b|^2) */
static inline void cdiv(double ar, double ai, double br, double bi, double *qr, double *qi)
{
    if (fabs(br) >= fabs(bi)) {
        double r = bi / br, den = br + bi * r;
        *qr = (ar + ai * r) / den;
        *qi = (ai - ar * r) / den;
    } else {
        double r = br / bi, den = bi + br * r;
        *qr = (ar * r + ai) / den;
        *qi = (ai * r - ar) / den;
    }
}

/* Right and left eigenvectors x, y of A = A0[d[k]] + A1[d[k]] / v[k] for its eigenvalue
   lam[k]: one step of inverse iteration from the vector of ones, (A - s I) x = 1 and
   (A - s I)^H y = 1 with s = lam + 1e-10 max(|lam|, 1) (an LU factorisation with partial
   pivoting, as LAPACK zgetrf/zgetrs, serves both), each normalised to unit 2-norm; then
   dlam = -y^H A1 x / (y^H x v^2), the derivative of lam with respect to v. ok[k] = 0 where
   the shifted matrix is exactly singular, the vectors are not finite or y^H x = 0. */
void crossing_vectors(long count, long nsys, const double *A0, const double *A1, const long *d,
                      const double *v, const double *lam, double *x_out, double *dlam,
                      int *ok)
{
    double Mr[N * N], Mi[N * N], xr[N], xi[N], yr[N], yi[N];
    int piv[N];
    for (long k = 0; k < count; k++) {
        if (d[k] < 0 || d[k] >= nsys) { ok[k] = -2; continue; }
        const double *a0 = A0 + d[k] * N * N, *a1 = A1 + d[k] * N * N, vk = v[k];
        const double lr = lam[2 * k], li = lam[2 * k + 1];
        const double sr = lr + 1e-10 * MAX2(sqrt(lr * lr + li * li), 1.0), si = li;
        for (int j = 0; j < N * N; j++) { Mr[j] = a0[j] + a1[j] / vk; Mi[j] = 0.0; }
        for (int j = 0; j < N; j++) { Mr[IDX(j, j)] -= sr; Mi[IDX(j, j)] = -si; }
        int good = 1;
        for (int c = 0; c < N && good; c++) {
            int p = c;
            double best = fabs(Mr[IDX(c, c)]) + fabs(Mi[IDX(c, c)]);
            for (int r = c + 1; r < N; r++) {
                double t = fabs(Mr[IDX(r, c)]) + fabs(Mi[IDX(r, c)]);
                if (t > best) { best = t; p = r; }
            }
            piv[c] = p;
            if (best == 0.0) { good = 0; break; }
            if (p != c)
                for (int j = 0; j < N; j++) {
                    double t = Mr[IDX(c, j)]; Mr[IDX(c, j)] = Mr[IDX(p, j)]; Mr[IDX(p, j)] = t;
                    t = Mi[IDX(c, j)]; Mi[IDX(c, j)] = Mi[IDX(p, j)]; Mi[IDX(p, j)] = t;
                }
            double ir, ii;
            cdiv(1.0, 0.0, Mr[IDX(c, c)], Mi[IDX(c, c)], &ir, &ii);
            for (int r = c + 1; r < N; r++) {
                double lr_ = Mr[IDX(r, c)] * ir - Mi[IDX(r, c)] * ii;
                double li_ = Mr[IDX(r, c)] * ii + Mi[IDX(r, c)] * ir;
                Mr[IDX(r, c)] = lr_; Mi[IDX(r, c)] = li_;
                for (int j = c + 1; j < N; j++) {
                    double ur = Mr[IDX(c, j)], ui = Mi[IDX(c, j)];
                    Mr[IDX(r, j)] -= lr_ * ur - li_ * ui;
                    Mi[IDX(r, j)] -= lr_ * ui + li_ * ur;
                }
            }
        }
        double *xo = x_out + 2 * N * k;
        if (!good) {
            ok[k] = 0;
            for (int j = 0; j < 2 * N; j++) xo[j] = NAN;
            dlam[2 * k] = dlam[2 * k + 1] = NAN;
            continue;
        }
        /* x: P L U x = 1 */
        for (int j = 0; j < N; j++) { xr[j] = 1.0; xi[j] = 0.0; }
        for (int c = 0; c < N; c++)
            if (piv[c] != c) {
                double t = xr[c]; xr[c] = xr[piv[c]]; xr[piv[c]] = t;
                t = xi[c]; xi[c] = xi[piv[c]]; xi[piv[c]] = t;
            }
        for (int r = 1; r < N; r++)
            for (int j = 0; j < r; j++) {
                xr[r] -= Mr[IDX(r, j)] * xr[j] - Mi[IDX(r, j)] * xi[j];
                xi[r] -= Mr[IDX(r, j)] * xi[j] + Mi[IDX(r, j)] * xr[j];
            }
        for (int r = N - 1; r >= 0; r--) {
            for (int j = r + 1; j < N; j++) {
                xr[r] -= Mr[IDX(r, j)] * xr[j] - Mi[IDX(r, j)] * xi[j];
                xi[r] -= Mr[IDX(r, j)] * xi[j] + Mi[IDX(r, j)] * xr[j];
            }
            cdiv(xr[r], xi[r], Mr[IDX(r, r)], Mi[IDX(r, r)], &xr[r], &xi[r]);
        }
        /* y: (P L U)^H y = U^H L^H P^T y = 1 */
        for (int r = 0; r < N; r++) {
            double br = 1.0, bi = 0.0;
            for (int j = 0; j < r; j++) { /* conj(U[j][r]) y[j] */
                br -= Mr[IDX(j, r)] * yr[j] + Mi[IDX(j, r)] * yi[j];
                bi -= Mr[IDX(j, r)] * yi[j] - Mi[IDX(j, r)] * yr[j];
            }
            cdiv(br, bi, Mr[IDX(r, r)], -Mi[IDX(r, r)], &yr[r], &yi[r]);
        }
        for (int r = N - 2; r >= 0; r--)
            for (int j = r + 1; j < N; j++) { /* conj(L[j][r]) y[j] */
                yr[r] -= Mr[IDX(j, r)] * yr[j] + Mi[IDX(j, r)] * yi[j];
                yi[r] -= Mr[IDX(j, r)] * yi[j] - Mi[IDX(j, r)] * yr[j];
            }
        for (int c = N - 1; c >= 0; c--)
            if (piv[c] != c) {
                double t = yr[c]; yr[c] = yr[piv[c]]; yr[piv[c]] = t;
                t = yi[c]; yi[c] = yi[piv[c]]; yi[piv[c]] = t;
            }
        double nx = 0.0, ny = 0.0;
        for (int j = 0; j < N; j++) {
            nx += xr[j] * xr[j] + xi[j] * xi[j];
            ny += yr[j] * yr[j] + yi[j] * yi[j];
        }
        nx = sqrt(nx); ny = sqrt(ny);
        double yxr = 0.0, yxi = 0.0, nr_ = 0.0, ni_ = 0.0;
        int finite = 1;
        for (int j = 0; j < N; j++) {
            xr[j] /= nx; xi[j] /= nx; yr[j] /= ny; yi[j] /= ny;
            finite &= isfinite(xr[j]) && isfinite(xi[j]) && isfinite(yr[j]) && isfinite(yi[j]);
            xo[2 * j] = xr[j]; xo[2 * j + 1] = xi[j];
        }
        for (int i = 0; i < N; i++) {
            double ar = 0.0, ai = 0.0; /* (A1 x)_i */
            for (int j = 0; j < N; j++) {
                ar += a1[IDX(i, j)] * xr[j];
                ai += a1[IDX(i, j)] * xi[j];
            }
            yxr += yr[i] * xr[i] + yi[i] * xi[i];
            yxi += yr[i] * xi[i] - yi[i] * xr[i];
            nr_ += yr[i] * ar + yi[i] * ai;
            ni_ += yr[i] * ai - yi[i] * ar;
        }
        ok[k] = finite && (yxr != 0.0 || yxi != 0.0);
        if (!ok[k]) { dlam[2 * k] = dlam[2 * k + 1] = NAN; continue; }
        cdiv(-nr_, -ni_, yxr * vk * vk, yxi * vk * vk, &dlam[2 * k], &dlam[2 * k + 1]);
    }
}

/* eigenvalues of A0[e] + A1[e] / v into w. Where A1[e] is diagonal, the off-diagonal part
   of the matrix, and with it the balancing, does not depend on v: the balancing of A0[e] is
   kept in plans[e] (state[e] = 1) and applied at every speed, the same numbers as balancing
   each matrix; state[e] = 0: not yet computed, 2: balanced matrix by matrix. */
static int affine_one(long e, double v, const double *A0, const double *A1, plan_t *plans,
                      int *state, double *w)
{
    double H[N * N];
    const double *a0 = A0 + e * N * N, *a1 = A1 + e * N * N;
    if (state[e] == 0) {
        int diagonal = 1;
        for (int i = 0; i < N && diagonal; i++)
            for (int j = 0; j < N; j++)
                if (i != j && a1[IDX(i, j)] != 0.0) { diagonal = 0; break; }
        state[e] = 2;
        if (diagonal) {
            memcpy(H, a0, sizeof H);
            if (balance_plan(H, &plans[e]) == 0) state[e] = 1;
        }
    }
    for (int j = 0; j < N * N; j++) H[j] = a0[j] + a1[j] / v;
    if (!all_finite(H)) return -1;
    if (state[e] == 1) {
        balance_apply(H, &plans[e]);
        return eig_balanced(H, &plans[e], w);
    }
    plan_t p;
    int info = balance_plan(H, &p);
    return info ? info : eig_balanced(H, &p, w);
}

/* eigenvalues of A0[d[k]] + A1[d[k]] / v[k] into w[k] (see affine_one) */
void affine_eigvals_batch(long count, long nsys, const double *A0, const double *A1,
                          const long *d, const double *v, plan_t *plans, int *state,
                          double *w, int *info)
{
    for (long k = 0; k < count; k++)
        info[k] = d[k] < 0 || d[k] >= nsys
                      ? -2 : affine_one(d[k], v[k], A0, A1, plans, state, w + 2 * N * k);
}

/* spectral abscissa of A0[d[k]] + A1[d[k]] / v[k]: the largest real part of the eigenvalues
   whose modulus exceeds neutral times the largest modulus (-inf if none), into g[k] */
void affine_abscissa_batch(long count, long nsys, const double *A0, const double *A1,
                           const long *d, const double *v, plan_t *plans, int *state,
                           double neutral, double *g, int *info)
{
    double w[2 * N];
    for (long k = 0; k < count; k++) {
        if (d[k] < 0 || d[k] >= nsys) { info[k] = -2; g[k] = NAN; continue; }
        info[k] = affine_one(d[k], v[k], A0, A1, plans, state, w);
        double radius = 0.0, best = -INFINITY, mag[N];
        for (int j = 0; j < N; j++) {
            mag[j] = norm3(w[2 * j], w[2 * j + 1], 0.0);
            radius = MAX2(radius, mag[j]);
        }
        for (int j = 0; j < N; j++)
            if (mag[j] > neutral * radius) best = MAX2(best, w[2 * j]);
        g[k] = best;
    }
}
"""

_P = ctypes.c_void_p
_ZGETRF, _ZGETRS = scipy.linalg.lapack.zgetrf, scipy.linalg.lapack.zgetrs


@cache
def _library(n: int, defines: tuple[str, ...] = ()):
    """The compiled solver for n x n matrices (C ``defines`` added to its build), or None
    (no compiler, or n out of range)."""
    if not 1 <= n <= MAX_STATES:
        return None
    lib = build_library("eigvals_small", _SOURCE, [f"-DN={n}", *defines], _FLAGS)
    if lib is None:
        return None
    lib.eigvals_batch.argtypes = [ctypes.c_long, _P, _P, _P]
    lib.eigvals_batch.restype = None
    lib.affine_eigvals_batch.argtypes = [ctypes.c_long, ctypes.c_long, *[_P] * 8]
    lib.affine_eigvals_batch.restype = None
    lib.affine_abscissa_batch.argtypes = [
        ctypes.c_long,
        ctypes.c_long,
        *[_P] * 6,
        ctypes.c_double,
        _P,
        _P,
    ]
    lib.affine_abscissa_batch.restype = None
    lib.plan_bytes.restype = ctypes.c_long
    lib.crossing_vectors.argtypes = [ctypes.c_long, ctypes.c_long, *[_P] * 8]
    lib.crossing_vectors.restype = None
    return lib


def compiled_available(n: int) -> bool:
    """True when the compiled solver for n x n matrices can be built and loaded."""
    return _library(n) is not None


def _fallback(w: np.ndarray, info: np.ndarray, matrices) -> np.ndarray:
    bad = np.flatnonzero(info)
    if bad.size:
        w[bad] = np.linalg.eigvals(matrices(bad))
    return w


def eigvals(A: np.ndarray) -> np.ndarray:
    """Eigenvalues of the real matrices ``A`` (..., n, n), as ``numpy.linalg.eigvals``
    (the same values to rounding; the order within a matrix may differ)."""
    A = np.asarray(A, dtype=float)
    n = A.shape[-1]
    lib = _library(n)
    if lib is None or A.ndim < 2 or A.shape[-2] != n:
        return np.linalg.eigvals(A)
    flat = np.ascontiguousarray(A.reshape(-1, n, n))
    m = flat.shape[0]
    w = np.empty((m, n), dtype=complex)
    info = np.empty(m, dtype=np.intc)
    if m:
        lib.eigvals_batch(m, flat.ctypes.data, w.ctypes.data, info.ctypes.data)
    return _fallback(w, info, lambda i: flat[i]).reshape(A.shape[:-1])


class AffineEigenvalues:
    """Eigenvalues of ``A0[d] + A1[d] / v`` for stacks ``A0``, ``A1`` (systems, n, n) and
    any list of (system, speed) pairs; the balancing of each system is computed at its
    first use and kept (see the module docstring). :meth:`vectors` gives the right and left
    eigenvectors of one eigenvalue per pair and its derivative with respect to ``v``.
    ``compiled=False`` (or :data:`COMPILED` False) computes the same by LAPACK through
    numpy (``dgeev``, batched LU solves)."""

    def __init__(self, A0: np.ndarray, A1: np.ndarray, compiled: bool | None = None) -> None:
        self.A0 = np.ascontiguousarray(A0, dtype=float)
        self.A1 = np.ascontiguousarray(A1, dtype=float)
        if self.A0.ndim != 3 or self.A0.shape != self.A1.shape:
            raise ValueError("A0 and A1 must be stacks of equal square matrices")
        self.n = self.A0.shape[-1]
        use = COMPILED if compiled is None else compiled
        self._lib = _library(self.n) if use and self.A0.shape[1] == self.n else None
        if self._lib is not None:
            plans = np.zeros(self.A0.shape[0] * self._lib.plan_bytes(), dtype=np.uint8)
            self._state = np.zeros(self.A0.shape[0], dtype=np.intc)
            self._plans = plans
            # addresses of the arrays every call passes (ctypes' .data costs ~1 us each);
            # the inputs and outputs of the calls in arrays kept with theirs (_inputs)
            self._fixed = (self.A0.shape[0], self.A0.ctypes.data, self.A1.ctypes.data)
            self._plan_ptrs = (plans.ctypes.data, self._state.ctypes.data)
            self._size = 0

    @property
    def compiled(self) -> bool:
        return self._lib is not None

    def matrices(self, design: np.ndarray, speeds: np.ndarray) -> np.ndarray:
        return self.A0[design] + self.A1[design] / speeds[:, None, None]

    def _inputs(self, design, speeds, eigenvalues=None) -> int:
        """Copy the inputs of one call into the kept arrays (grown as needed)."""
        k = len(design)
        if k > self._size or self._size == 0:
            size, n = max(k, 2 * self._size, 16), self.n
            self._d, self._v = np.empty(size, dtype=np.int_), np.empty(size)
            self._lam, self._dlam = np.empty(size, dtype=complex), np.empty(size, dtype=complex)
            self._w, self._x = np.empty((size, n), dtype=complex), np.empty((size, n), complex)
            self._g, self._info = np.empty(size), np.empty(size, dtype=np.intc)
            names = ("_d", "_v", "_lam", "_dlam", "_w", "_x", "_g", "_info")
            self._ptr = {name: getattr(self, name).ctypes.data for name in names}
            self._size = size
        self._d[:k] = design
        self._v[:k] = speeds
        if eigenvalues is not None:
            self._lam[:k] = eigenvalues
        return k

    def _failed(self, k: int) -> np.ndarray:
        """Indices of the matrices of the last call the compiled solver left to LAPACK;
        IndexError for a system index out of range (checked in C)."""
        info = self._info[:k]
        if (info == -2).any():
            raise IndexError(f"system index out of range 0..{self.A0.shape[0] - 1}")
        return np.flatnonzero(info)

    def __call__(self, design: np.ndarray, speeds: np.ndarray) -> np.ndarray:
        """Eigenvalues (k, n) of the systems ``design`` (k,) at ``speeds`` (k,) m/s."""
        if self._lib is None:
            return np.linalg.eigvals(self.matrices(np.asarray(design), np.asarray(speeds)))
        k, p = self._inputs(design, speeds), self._ptr
        if k == 0:
            return np.empty((0, self.n), dtype=complex)
        self._lib.affine_eigvals_batch(
            k, *self._fixed, p["_d"], p["_v"], *self._plan_ptrs, p["_w"], p["_info"]
        )
        w = self._w[:k].copy()
        if self._info[:k].any():
            bad = self._failed(k)
            w[bad] = np.linalg.eigvals(self.matrices(self._d[bad], self._v[bad]))
        return w

    def abscissa(self, design: np.ndarray, speeds: np.ndarray, neutral: float) -> np.ndarray:
        """Largest real part (k,) of the eigenvalues of the systems ``design`` at ``speeds``
        whose modulus exceeds ``neutral`` times the largest (structural zeros left out;
        -inf if none)."""
        if self._lib is None:
            return _abscissa(
                np.linalg.eigvals(self.matrices(np.asarray(design), np.asarray(speeds))), neutral
            )
        k, p = self._inputs(design, speeds), self._ptr
        if k == 0:
            return np.empty(0)
        self._lib.affine_abscissa_batch(
            k, *self._fixed, p["_d"], p["_v"], *self._plan_ptrs, neutral, p["_g"], p["_info"]
        )
        g = self._g[:k].copy()
        if self._info[:k].any():
            bad = self._failed(k)
            eigs = np.linalg.eigvals(self.matrices(self._d[bad], self._v[bad]))
            g[bad] = _abscissa(eigs, neutral)
        return g

    def vectors(
        self, design: np.ndarray, speeds: np.ndarray, eigenvalues: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For each system ``design[k]`` at ``speeds[k]`` and its eigenvalue
        ``eigenvalues[k]``: the right eigenvector x (unit 2-norm), the derivative
        ``d lambda / dV = -y^H A1 x / (y^H x V^2)`` with the left eigenvector y, and whether
        both are usable. One step of inverse iteration from the vector of ones on
        ``A - s I``, ``s = lambda + 1e-10 max(|lambda|, 1)`` (never exactly singular, and
        the step still gains ``|gap| / 1e-10`` on the other eigenvectors), one LU
        factorisation with partial pivoting for both vectors."""
        if self._lib is None:
            d, v = np.asarray(design), np.asarray(speeds, dtype=float)
            lam = np.asarray(eigenvalues, dtype=complex)
            return _vectors_numpy(self.matrices(d, v), self.A1[d], v, lam)
        k, p = self._inputs(design, speeds, eigenvalues), self._ptr
        self._lib.crossing_vectors(
            k, *self._fixed, p["_d"], p["_v"], p["_lam"], p["_x"], p["_dlam"], p["_info"]
        )
        ok = self._info[:k]
        if (ok == -2).any():
            self._failed(k)
        return self._x[:k].copy(), self._dlam[:k].copy(), ok == 1


def _abscissa(eigs: np.ndarray, neutral: float) -> np.ndarray:
    mag = np.abs(eigs)
    part = np.where(mag > neutral * mag.max(axis=-1, keepdims=True), eigs.real, -np.inf)
    return part.max(axis=-1)


def _vectors_numpy(
    A: np.ndarray, A1: np.ndarray, v: np.ndarray, lam: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:meth:`AffineEigenvalues.vectors` by LAPACK: ``zgetrf``/``zgetrs`` for one system,
    numpy's batched solves for several."""
    k, n = A.shape[0], A.shape[-1]
    if k == 1:  # one system: LAPACK's LU directly, as lu_factor/lu_solve call it
        lam0 = complex(lam[0])
        shift = lam0 + 1e-10 * max(abs(lam0), 1.0)
        with np.errstate(all="ignore"):
            lu, piv, _ = _ZGETRF(A[0] - shift * np.eye(n), overwrite_a=True)
            ones = np.ones(n, dtype=complex)
            x = _ZGETRS(lu, piv, ones, trans=0)[0]
            y = _ZGETRS(lu, piv, ones, trans=2)[0]  # (A - s I)^H y = 1
            x, y = x / np.linalg.norm(x), y / np.linalg.norm(y)
            yx = np.vdot(y, x)
            ok = bool(np.all(np.isfinite(x)) and np.all(np.isfinite(y)) and abs(yx) > 0)
            dlam = -np.vdot(y, A1[0] @ x) / (yx * v[0] ** 2)
        return x[None], np.array([dlam]), np.array([ok])
    shift = lam + 1e-10 * np.maximum(np.abs(lam), 1.0)
    M = A - shift[:, None, None] * np.eye(n)
    rhs = np.ones((k, n, 1), dtype=complex)
    with np.errstate(all="ignore"):
        try:
            x = np.linalg.solve(M, rhs)[..., 0]
            y = np.linalg.solve(np.conj(np.swapaxes(M, 1, 2)), rhs)[..., 0]
        except np.linalg.LinAlgError:  # an exactly singular shift
            nan = np.full((k, n), np.nan, dtype=complex)
            return nan, np.full(k, np.nan, dtype=complex), np.zeros(k, dtype=bool)
        x = x / np.linalg.norm(x, axis=1, keepdims=True)
        y = y / np.linalg.norm(y, axis=1, keepdims=True)
        yx = np.sum(np.conj(y) * x, axis=1)
        ok = np.isfinite(x).all(axis=1) & np.isfinite(y).all(axis=1) & (np.abs(yx) > 0)
        dlam = -np.sum(np.conj(y) * np.einsum("kij,kj->ki", A1, x), axis=1) / (yx * v**2)
    return x, dlam, ok
