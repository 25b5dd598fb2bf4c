
/* calibopt: Kalman filter with unknowns entering affinely; whitened innovations (see kalman.py). */
#include <math.h>
#include <string.h>
#define MZ @MAXZ@
#define MT @MAXTH@

#define CO_T double
#define CO_ZERO 0.0
#define CO_SPLAT(x) (x)
#define CO_SQRT(x) sqrt(x)
#define CO_IS_ZERO(f) ((f) == 0.0)
#define CO_NODE_NAME co_node
#define CO_NODE_PARAMS
#define CO_NODE_WORK \
  double Pn[MZ * MZ], T[MZ * MZ], Tt[MZ * MZ], mn[MZ], Mn[MZ * MT], PHt[MZ * 2], TH[MZ * 2], K[MZ * 2], E[2 * MT];
@NODE@
/* The filter over pre-assembled matrices (kalman.py assembles them in numpy). */
int co_kalman(long n, int nz, int nt, const double* F, const double* G, const double* Q, const double* H,
              const double* Pi, const double* e0, const double* rec, double rw, const double* P0,
              const double* M0, double* we0, double* wE, double* Sout) {
  double P[MZ * MZ], m[MZ], M[MZ * MT];
  long j, k = 0;
  int a;
  memcpy(P, P0, sizeof(double) * nz * nz);
  memcpy(M, M0, sizeof(double) * nz * nt);
  for (a = 0; a < nz; ++a) m[a] = 0.0;
  for (j = 0; j < n; ++j) {
    int r = rec[j] != 0.0;
    co_node(nz, nz, nt, nt, nt, F + j * nz * nz, G + j * nz * nt, Q + j * nz * nz, H + j * 2 * nz, Pi + j * 2 * nt, r,
            e0 + 2 * k, rw, P, m, M, we0 + 2 * k, wE + 2 * k * nt, Sout + 4 * k);
    k += r;
  }
  return 0;
}

/* The filter straight from the sample Jacobians of nodes j0 .. j0 + n - 1 (column-major per node, as the
   generated code writes them): F, Gam, Q, H, Pi of every node are assembled here as innovation_rows does in
   numpy (same formulas), so no per-node matrix is stored. (m, M, P) are carried in and out: a long record is
   filtered chunk by chunk. cfg = (rw, gyro variance scale, markov a, markov q, bias a, bias q, has markov,
   has bias). rec: the recorded flags of each node's two readings (n x 2): a recorded reading drove the loop as
   recorded (input-driven) and is measured; a missing one drives it as its prediction and its noise (closed loop),
   and its measurement row is zero (H, Pi and the innovation), which makes the update the scalar one of the other
   reading exactly (S is diagonal there, the missing row's gain and whitened row are 0).
   Resets: absolute nodes (sorted) and tangents (nres x nx x nt0). Returns the recorded rows written. */
static inline __attribute__((always_inline)) long co_fused_impl(
    long n, long j0, int nx, int ne, int npar, int nper, int nt0, int nz, int nt,
    const double* Gx, const double* Gp, const double* Gn, const double* Hx, const double* Hp,
    const double* Qg, const double* rec, const double* e0, const double* Tm, const long* dcols,
    const double* per, const double* cfg, long nres, const long* res_node,
    const double* res_tan, double* m, double* M, double* P, double* we0, double* wE,
    double* Sout) {
  double F[MZ * MZ], G[MZ * MT], Q[MZ * MZ], H[2 * MZ], Pi[2 * MT], gpp[MZ * MT], hpp[2 * MT];
  const double rw = cfg[0], qs = cfg[1], ma = cfg[2], mq = cfg[3], ba = cfg[4], bq = cfg[5];
  const int has_m = cfg[6] != 0.0, has_b = cfg[7] != 0.0;
  const int ig = nx, ib = nx + 2 * has_m;
  const int n_t = nt - nper - npar, sper = n_t, spar = n_t + nper;
  long j, k = 0, rr = 0;
  int a, b, c, i;
  while (rr < nres && res_node[rr] <= j0) ++rr;
  for (j = 0; j < n; ++j) {
    const double* gx = Gx + j * nx * nx;
    const double* gp = Gp + j * nx * ne;
    const double* gn = Gn + j * nx * 2;
    const double* hx = Hx + j * 2 * nx;
    const double* hp = Hp + j * 2 * ne;
    const double* qg = Qg + j * nx * nx;
    const double o0 = rec[2 * j], o1 = rec[2 * j + 1];  /* 1: that reading recorded, 0: missing */
    const double u0 = 1.0 - o0, u1 = 1.0 - o1;
    const int r = o0 != 0.0 || o1 != 0.0;
    double e0l[2] = {0.0, 0.0};
@ASSEMBLE@
    if (r) { e0l[0] = o0 != 0.0 ? e0[2 * k] : 0.0; e0l[1] = o1 != 0.0 ? e0[2 * k + 1] : 0.0; }
    if (rr < nres && res_node[rr] == j0 + j + 1) {
      /* the transition into a reset node: the loop state is free again (new nuisance columns) */
      const double* tan = res_tan + rr * nx * nt0;
      for (a = 0; a < nx; ++a) {
        for (c = 0; c < nz; ++c) { F[a * nz + c] = 0.0; Q[a * nz + c] = 0.0; Q[c * nz + a] = 0.0; }
        for (b = 0; b < nt; ++b) G[a * nt + b] = 0.0;
        for (c = 0; c < nt0; ++c) G[a * nt + nt0 * (rr + 1) + c] = tan[a * nt0 + c];
      }
      ++rr;
    }
    if (nres == 0 || rr >= nres)  /* every column in play (the stops-only problem at its last stop too) */
      co_node(nz, nx, nt, nt, nt, F, G, Q, H, Pi, r, e0l, rw, P, m, M, we0 + 2 * k, wE + 2 * k * nt,
              Sout ? Sout + 4 * k : 0);
    else  /* the stops after the next reset: their initial states' columns are still zero */
      co_node(nz, nx, nt, nt0 * (int)(rr + 1), n_t, F, G, Q, H, Pi, r, e0l, rw, P, m, M, we0 + 2 * k,
              wE + 2 * k * nt, Sout ? Sout + 4 * k : 0);
    k += r;
  }
  return k;
}

long co_kalman_fused(long n, long j0, int nx, int ne, int npar, int nper, int nt0, int nz, int nt,
                     const double* Gx, const double* Gp, const double* Gn, const double* Hx, const double* Hp,
                     const double* Qg, const double* rec, const double* e0, const double* Tm, const long* dcols,
                     const double* per, const double* cfg, long nres, const long* res_node,
                     const double* res_tan, double* m, double* M, double* P, double* we0, double* wE,
                     double* Sout) {
#ifdef CO_FIX_NZ
  /* the model's sizes this library was built for are constants of the loops (unrolled, vectorised); the unknowns'
     count is the caller's (one library per model, not one per problem: the stops-only problems add a stop's initial
     state per stop, and second_order_leo's first design built 16 of these at 5-13 s of gcc each; nt as a constant
     was no faster, measured, and the rows are bitwise the same) */
  if (nx == CO_FIX_NX && ne == CO_FIX_NE && npar == CO_FIX_NPAR && nz == CO_FIX_NZ)
    return co_fused_impl(n, j0, CO_FIX_NX, CO_FIX_NE, CO_FIX_NPAR, nper, nt0, CO_FIX_NZ, nt, Gx, Gp, Gn,
                         Hx, Hp, Qg, rec, e0, Tm, dcols, per, cfg, nres, res_node, res_tan, m, M, P, we0, wE, Sout);
#endif
  return co_fused_impl(n, j0, nx, ne, npar, nper, nt0, nz, nt, Gx, Gp, Gn, Hx, Hp, Qg, rec, e0, Tm, dcols, per,
                       cfg, nres, res_node, res_tan, m, M, P, we0, wE, Sout);
}
