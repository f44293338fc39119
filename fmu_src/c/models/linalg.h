/*
 * linalg.h: the small dense linear algebra of the native controller (row-major double
 * arrays, sizes up to LA_MAX): the matrix exponential of its exact step, the Lyapunov
 * equation of eq. 10 and the symmetric eigenvalues of the checks. The same algorithms as
 * racfmu.runtime.linear, so that the native and the Python FMUs differ by rounding only.
 */
#ifndef RACFMU_LINALG_H
#define RACFMU_LINALG_H

#define LA_MAX 16

/* E = e^M (n x n, n <= LA_MAX): scaling and squaring of the degree-18 Taylor series, M
   scaled by 2^-s until its 1-norm is at most 1/2 (racfmu.runtime.linear.expm). */
void la_expm(int n, const double *M, double *E);

/* P (n x n, n <= 4) solving A^T P + P A = -q I by the Kronecker form and la_solve,
   symmetrized; returns nonzero when the system is singular or P not finite. */
int la_lyapunov(int n, const double *A, double q, double *P);

/* X (n x m) with A X = B (A n x n, B n x m, n, m <= LA_MAX) by Gaussian elimination with
   partial pivoting (racfmu.runtime.linear.solve, the same order); returns nonzero when a
   pivot is 0 or X is not finite. */
int la_solve(int n, int m, const double *A, const double *B, double *X);

/* The smallest eigenvalue of the symmetric part of S (n x n, n <= LA_MAX; Jacobi). */
double la_min_eig_sym(int n, const double *S);

/* x^a: for an integral a in [0, 64] the product x * x * ... * x, left to right (the same
   bits on every platform: a libm's pow() need not be correctly rounded, mingw's is not);
   otherwise pow(x, a). racfmu.runtime.common.power is the same function. */
double la_power(double x, double a);

#endif
