/* Small dense linear algebra in float64 (row-major): LU with partial pivoting, products, the
 * spectral radius by normalised repeated squaring, and the discrete algebraic Riccati equation by
 * the structure-preserving doubling algorithm (SDA; Chu, Fan, Lin 2005):
 *   A0 = A, G0 = B R^-1 B', H0 = Q;  W = I + G H;
 *   A+ = A W^-1 A,  G+ = G + A W^-1 G A',  H+ = H + A' H W^-1 A;  H -> P (quadratically).
 * Doubling rather than Newton-Kleinman: it needs no stabilising initial gain (a learned model's
 * A is often unstable) and no Lyapunov solver; each iteration is a few n x n solves. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "tc_internal.h"

int tc_lu_solve(int n, double *M, int nrhs, double *X)
{
    int i, j, k, p;
    double scale = 0.0;
    for (i = 0; i < n * n; ++i)
        scale = fmax(scale, fabs(M[i]));
    if (!(scale > 0) || !isfinite(scale))
        return -1;
    for (k = 0; k < n; ++k) {
        double best = fabs(M[k * n + k]);
        p = k;
        for (i = k + 1; i < n; ++i)
            if (fabs(M[i * n + k]) > best) {
                best = fabs(M[i * n + k]);
                p = i;
            }
        if (best <= 1e-300 || best < 1e-15 * scale)
            return -1;
        if (p != k) {
            for (j = 0; j < n; ++j) {
                double t = M[k * n + j]; M[k * n + j] = M[p * n + j]; M[p * n + j] = t;
            }
            for (j = 0; j < nrhs; ++j) {
                double t = X[k * nrhs + j]; X[k * nrhs + j] = X[p * nrhs + j]; X[p * nrhs + j] = t;
            }
        }
        for (i = k + 1; i < n; ++i) {
            double f = M[i * n + k] / M[k * n + k];
            if (f == 0.0)
                continue;
            for (j = k + 1; j < n; ++j)
                M[i * n + j] -= f * M[k * n + j];
            for (j = 0; j < nrhs; ++j)
                X[i * nrhs + j] -= f * X[k * nrhs + j];
        }
    }
    for (k = n - 1; k >= 0; --k)
        for (j = 0; j < nrhs; ++j) {
            double s = X[k * nrhs + j];
            for (i = k + 1; i < n; ++i)
                s -= M[k * n + i] * X[i * nrhs + j];
            X[k * nrhs + j] = s / M[k * n + k];
        }
    return 0;
}

void tc_matmul(int r, int k, int c, const double *A, const double *B, double *C)
{
    int i, j, l;
    for (i = 0; i < r; ++i)
        for (j = 0; j < c; ++j) {
            double s = 0.0;
            for (l = 0; l < k; ++l)
                s += A[i * k + l] * B[l * c + j];
            C[i * c + j] = s;
        }
}

static void transpose(int r, int c, const double *A, double *At)
{
    int i, j;
    for (i = 0; i < r; ++i)
        for (j = 0; j < c; ++j)
            At[j * r + i] = A[i * c + j];
}

static double fro(int len, const double *A)
{
    double s = 0.0;
    int i;
    for (i = 0; i < len; ++i)
        s += A[i] * A[i];
    return sqrt(s);
}

/* rho(M) = lim ||M^(2^j)||^(2^-j); with M^(2^j) = exp(c_j) N_j, ||N_j|| = 1 the scale stays finite. */
double tc_spectral_radius(int n, const double *M)
{
    double N[TC_MAX_N * TC_MAX_N * 4], T[TC_MAX_N * TC_MAX_N * 4];
    double c, s, w = 1.0, logr;
    int j, i, nn = n * n;
    if (n < 1 || n > 2 * TC_MAX_N)
        return NAN;
    s = fro(nn, M);
    if (!isfinite(s))
        return NAN;
    if (s == 0.0)
        return 0.0;
    for (i = 0; i < nn; ++i)
        N[i] = M[i] / s;
    c = log(s);
    logr = c;
    for (j = 0; j < 60; ++j) {
        tc_matmul(n, n, n, N, N, T);
        s = fro(nn, T);
        if (s == 0.0)
            return 0.0; /* nilpotent */
        for (i = 0; i < nn; ++i)
            N[i] = T[i] / s;
        c = 2.0 * c + log(s);
        w *= 0.5;
        logr = c * w; /* log ||M^(2^(j+1))||^(2^-(j+1)) */
    }
    return exp(logr);
}

static double dare_residual(int n, int m, const double *A, const double *B, const double *Q, const double *R,
                            const double *P)
{
    double BtP[TC_MAX_M * TC_MAX_N * 2], S[TC_MAX_M * TC_MAX_M], X[TC_MAX_M * TC_MAX_N * 2];
    double AtP[TC_MAX_N * TC_MAX_N * 4], rhs[TC_MAX_N * TC_MAX_N * 4], At[TC_MAX_N * TC_MAX_N * 4];
    double Bt[TC_MAX_M * TC_MAX_N * 2], PB[TC_MAX_N * TC_MAX_M * 2], AtPB[TC_MAX_N * TC_MAX_M * 2], tmp;
    int i, j, l;
    transpose(n, n, A, At);
    transpose(n, m, B, Bt);
    tc_matmul(m, n, n, Bt, P, BtP);
    tc_matmul(m, n, m, BtP, B, S);
    for (i = 0; i < m * m; ++i)
        S[i] += R[i];
    tc_matmul(m, n, n, BtP, A, X);
    if (tc_lu_solve(m, S, n, X) != 0)
        return INFINITY;
    tc_matmul(n, n, n, At, P, AtP);
    tc_matmul(n, n, n, AtP, A, rhs);
    tc_matmul(n, n, m, P, B, PB);
    tc_matmul(n, n, m, At, PB, AtPB);
    for (i = 0; i < n; ++i)
        for (j = 0; j < n; ++j) {
            tmp = 0.0;
            for (l = 0; l < m; ++l)
                tmp += AtPB[i * m + l] * X[l * n + j];
            rhs[i * n + j] += Q[i * n + j] - tmp - P[i * n + j];
        }
    return fro(n * n, rhs) / fmax(1.0, fro(n * n, P));
}

int tc_dare(int n, int m, const double *A, const double *B, const double *Q, const double *R, double *K, double *P,
            double *residual, double *radius, char *err, size_t err_len)
{
    enum { NN = TC_MAX_N * TC_MAX_N * 4 };
    double Ak[NN], G[NN], H[NN], W[NN], X[NN], Y[NN], T1[NN], T2[NN], Rinv_Bt[TC_MAX_M * TC_MAX_N * 2];
    double Rc[TC_MAX_M * TC_MAX_M], Bt[TC_MAX_M * TC_MAX_N * 2], S[TC_MAX_M * TC_MAX_M], BtP[TC_MAX_M * TC_MAX_N * 2];
    double Acl[NN], res, rad;
    int it, i, j, nn = n * n, converged = 0;
    if (residual) *residual = NAN;
    if (radius) *radius = NAN;
    if (n < 1 || n > TC_MAX_N || m < 1 || m > TC_MAX_M || A == NULL || B == NULL || Q == NULL || R == NULL ||
        K == NULL || P == NULL) {
        tc_errorf(err, err_len, "tc_dare: bad arguments (n %d, m %d)", n, m);
        return -1;
    }
    for (i = 0; i < nn; ++i)
        if (!isfinite(A[i]) || !isfinite(Q[i])) { tc_errorf(err, err_len, "A or Q is not finite"); return -1; }
    for (i = 0; i < n * m; ++i)
        if (!isfinite(B[i])) { tc_errorf(err, err_len, "B is not finite"); return -1; }
    for (i = 0; i < m * m; ++i)
        if (!isfinite(R[i])) { tc_errorf(err, err_len, "R is not finite"); return -1; }
    /* G0 = B R^-1 B' */
    transpose(n, m, B, Bt);
    memcpy(Rc, R, sizeof(double) * (size_t)(m * m));
    memcpy(Rinv_Bt, Bt, sizeof(double) * (size_t)(m * n));
    if (tc_lu_solve(m, Rc, n, Rinv_Bt) != 0) {
        tc_errorf(err, err_len, "R is singular");
        return -1;
    }
    tc_matmul(n, m, n, B, Rinv_Bt, G);
    memcpy(Ak, A, sizeof(double) * (size_t)nn);
    memcpy(H, Q, sizeof(double) * (size_t)nn);
    for (it = 0; it < 100; ++it) {
        double dH, nH;
        /* W = I + G H; X = W^-1 A; Y = W^-1 G */
        tc_matmul(n, n, n, G, H, W);
        for (i = 0; i < n; ++i)
            W[i * n + i] += 1.0;
        memcpy(T1, W, sizeof(double) * (size_t)nn);
        for (i = 0; i < n; ++i)
            for (j = 0; j < n; ++j) {
                X[i * 2 * n + j] = Ak[i * n + j];
                X[i * 2 * n + n + j] = G[i * n + j];
            }
        if (tc_lu_solve(n, T1, 2 * n, X) != 0) {
            tc_errorf(err, err_len, "doubling: I + G H is singular at iteration %d", it);
            return -1;
        }
        for (i = 0; i < n; ++i)
            for (j = 0; j < n; ++j) {
                T1[i * n + j] = X[i * 2 * n + j];     /* W^-1 A */
                Y[i * n + j] = X[i * 2 * n + n + j];  /* W^-1 G */
            }
        /* H+ = H + A' H W^-1 A */
        transpose(n, n, Ak, T2);          /* A' */
        tc_matmul(n, n, n, T2, H, W);     /* A' H */
        tc_matmul(n, n, n, W, T1, X);     /* A' H W^-1 A */
        dH = fro(nn, X);
        for (i = 0; i < nn; ++i)
            H[i] += X[i];
        /* G+ = G + A W^-1 G A' */
        tc_matmul(n, n, n, Ak, Y, W);
        tc_matmul(n, n, n, W, T2, X);
        for (i = 0; i < nn; ++i)
            G[i] += X[i];
        /* A+ = A W^-1 A */
        tc_matmul(n, n, n, Ak, T1, W);
        memcpy(Ak, W, sizeof(double) * (size_t)nn);
        nH = fro(nn, H);
        if (!isfinite(nH) || !isfinite(fro(nn, G)) || !isfinite(fro(nn, Ak))) {
            tc_errorf(err, err_len, "doubling diverged at iteration %d (no stabilising solution)", it);
            return -1;
        }
        if (dH <= 1e-15 * nH) {
            converged = 1;
            break;
        }
    }
    if (!converged) {
        tc_errorf(err, err_len, "doubling did not converge in 100 iterations");
        return -1;
    }
    for (i = 0; i < n; ++i)
        for (j = 0; j < n; ++j)
            P[i * n + j] = 0.5 * (H[i * n + j] + H[j * n + i]);
    /* K = (R + B'PB)^-1 B'PA */
    tc_matmul(m, n, n, Bt, P, BtP);
    tc_matmul(m, n, m, BtP, B, S);
    for (i = 0; i < m * m; ++i)
        S[i] += R[i];
    tc_matmul(m, n, n, BtP, A, K);
    if (tc_lu_solve(m, S, n, K) != 0) {
        tc_errorf(err, err_len, "R + B'PB is singular");
        return -1;
    }
    res = dare_residual(n, m, A, B, Q, R, P);
    tc_matmul(n, m, n, B, K, Acl);
    for (i = 0; i < nn; ++i)
        Acl[i] = A[i] - Acl[i];
    rad = tc_spectral_radius(n, Acl);
    if (residual) *residual = res;
    if (radius) *radius = rad;
    if (!(res <= 1e-8)) {
        tc_errorf(err, err_len, "DARE not converged: relative residual %.3g", res);
        return 1;
    }
    if (!(rad < 1.0 - 1e-9)) {
        tc_errorf(err, err_len, "gain not stabilising: closed-loop spectral radius %.6g", rad);
        return 1;
    }
    return 0;
}
