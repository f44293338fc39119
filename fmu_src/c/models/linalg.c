/* linalg.c: see linalg.h. */
#include "linalg.h"

#include <math.h>
#include <string.h>

static void matmul(int n, const double *A, const double *B, double *C)
{
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            double acc = 0.0;
            for (int k = 0; k < n; k++) acc += A[i * n + k] * B[k * n + j];
            C[i * n + j] = acc;
        }
}

void la_expm(int n, const double *M, double *E)
{
    double A[LA_MAX * LA_MAX], term[LA_MAX * LA_MAX], tmp[LA_MAX * LA_MAX];
    double norm = 0.0;
    for (int j = 0; j < n; j++) {
        double col = 0.0;
        for (int i = 0; i < n; i++) col += fabs(M[i * n + j]);
        if (col > norm) norm = col;
    }
    int s = norm > 0.5 ? (int)ceil(log2(norm / 0.5)) : 0;
    if (s < 0) s = 0;
    double scale = ldexp(1.0, s);
    for (int i = 0; i < n * n; i++) A[i] = M[i] / scale;
    memset(term, 0, sizeof(double) * (size_t)(n * n));
    for (int i = 0; i < n; i++) term[i * n + i] = 1.0;
    memcpy(E, term, sizeof(double) * (size_t)(n * n));
    for (int k = 1; k <= 18; k++) {
        matmul(n, term, A, tmp);
        for (int i = 0; i < n * n; i++) {
            term[i] = tmp[i] / k;
            E[i] += term[i];
        }
    }
    for (int q = 0; q < s; q++) {
        matmul(n, E, E, tmp);
        memcpy(E, tmp, sizeof(double) * (size_t)(n * n));
    }
}

int la_lyapunov(int n, const double *A, double q, double *P)
{
    /* unknown p = vec(P) column-major: (I kron A^T + A^T kron I) p = vec(-q I) */
    enum { NN = 16 };
    int m = n * n;
    double K[NN * NN] = {0.0}, rhs[NN] = {0.0}, p[NN];
    if (n > 4) return -1;
    for (int i = 0; i < n; i++)         /* block row */
        for (int a = 0; a < n; a++)     /* row inside the block */
            for (int j = 0; j < n; j++) /* block column */
                for (int b = 0; b < n; b++) {
                    double v = 0.0;
                    if (i == j) v += A[b * n + a]; /* I kron A^T */
                    if (a == b) v += A[j * n + i]; /* A^T kron I */
                    K[(i * n + a) * m + j * n + b] = v;
                }
    for (int i = 0; i < n; i++) rhs[i * n + i] = -q;
    if (la_solve(m, 1, K, rhs, p) != 0) return -1;
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) P[i * n + j] = p[j * n + i]; /* column-major */
    for (int i = 0; i < n; i++)
        for (int j = i + 1; j < n; j++) {
            double s = 0.5 * (P[i * n + j] + P[j * n + i]);
            P[i * n + j] = P[j * n + i] = s;
        }
    return 0;
}

int la_solve(int n, int m, const double *A, const double *B, double *X)
{
    double K[LA_MAX][2 * LA_MAX];
    const int w = n + m;
    for (int i = 0; i < n; i++) {
        for (int j = 0; j < n; j++) K[i][j] = A[i * n + j];
        for (int j = 0; j < m; j++) K[i][n + j] = B[i * m + j];
    }
    for (int col = 0; col < n; col++) {
        int piv = col;
        for (int r = col + 1; r < n; r++)
            if (fabs(K[r][col]) > fabs(K[piv][col])) piv = r;
        if (!(fabs(K[piv][col]) > 0.0)) return -1;
        if (piv != col)
            for (int c = 0; c < w; c++) {
                double t = K[col][c];
                K[col][c] = K[piv][c];
                K[piv][c] = t;
            }
        for (int r = col + 1; r < n; r++) {
            double f = K[r][col] / K[col][col];
            for (int c = col; c < w; c++) K[r][c] -= f * K[col][c];
        }
    }
    for (int j = 0; j < m; j++)
        for (int r = n - 1; r >= 0; r--) {
            double acc = K[r][n + j];
            for (int c = r + 1; c < n; c++) acc -= K[r][c] * X[c * m + j];
            X[r * m + j] = acc / K[r][r];
        }
    for (int i = 0; i < n * m; i++)
        if (!isfinite(X[i])) return -1;
    return 0;
}

double la_min_eig_sym(int n, const double *S)
{
    double a[LA_MAX][LA_MAX];
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) a[i][j] = 0.5 * (S[i * n + j] + S[j * n + i]);
    for (int sweep = 0; sweep < 100; sweep++) {
        double off = 0.0;
        for (int i = 0; i < n; i++)
            for (int j = i + 1; j < n; j++) off += a[i][j] * a[i][j];
        if (off < 1e-300) break;
        for (int p = 0; p < n; p++)
            for (int q = p + 1; q < n; q++) {
                if (a[p][q] == 0.0) continue;
                double theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                double t = (theta >= 0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
                double c = 1.0 / sqrt(t * t + 1.0), s = t * c;
                for (int k = 0; k < n; k++) { /* columns p, q */
                    double akp = a[k][p], akq = a[k][q];
                    a[k][p] = c * akp - s * akq;
                    a[k][q] = s * akp + c * akq;
                }
                for (int k = 0; k < n; k++) { /* rows p, q */
                    double apk = a[p][k], aqk = a[q][k];
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
            }
    }
    double lo = a[0][0];
    for (int i = 1; i < n; i++)
        if (a[i][i] < lo) lo = a[i][i];
    return lo;
}

double la_power(double x, double a)
{
    if (a >= 0.0 && a <= 64.0 && a == floor(a)) {
        double r = 1.0;
        for (int i = 0; i < (int)a; i++) r *= x;
        return r;
    }
    return pow(x, a);
}
