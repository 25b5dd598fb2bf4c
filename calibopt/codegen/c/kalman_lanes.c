
/* calibopt: the Kalman filter of kalman.c for several fits at once, one fit per SIMD lane (the Monte Carlo's draws
   in lockstep: one grid, one program, one model; their Jacobians, innovations, starts and filter states their
   own). Every lane's arithmetic is kalman.c's co_fused_impl / co_node element for element, in the same order, so
   each lane's rows are bitwise the ones of its fit alone (gcc -ffp-contract=off); only a skip of a zero
   transition element is taken when it is zero in every lane (adding 0 * M leaves M as it is). */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#define MZ @MAXZ@
#define MT @MAXTH@
#ifndef CO_W
#define CO_W @LANES@
typedef double co_vec __attribute__((vector_size(8 * CO_W)));
#define CO_B(c) (((co_vec){0}) + (c))
static inline co_vec co_vsqrt(co_vec x) { co_vec r; int i; for (i = 0; i < CO_W; ++i) r[i] = sqrt(x[i]); return r; }
#endif
static inline int co_zero(co_vec x) { int i; for (i = 0; i < CO_W; ++i) if (x[i] != 0.0) return 0; return 1; }
/* the sample Jacobians of one node for nl fits, one per lane (sample_map_node_lanes*.c, a library of the model's) */
typedef int (*co_jac_node_t)(long j, long nl, const double* const* X, const double* const* Pp, long p_stride,
                             const double* U, const double* const* Y, const double* rec, double h, co_vec* gx,
                             co_vec* gp, co_vec* gn, co_vec* hx, co_vec* hp, co_vec* qg, co_vec* xn, co_vec* h0);
typedef struct { co_vec *Pn, *T, *Tt, *mn, *Mn, *PHt, *TH, *K, *E; } co_work;
#define CO_T co_vec
#define CO_ZERO CO_B(0.0)
#define CO_SPLAT(x) CO_B(x)
#define CO_SQRT(x) co_vsqrt(x)
#define CO_IS_ZERO(f) co_zero(f)
#define CO_NODE_NAME co_node_v
#define CO_NODE_PARAMS , co_work* wk
#define CO_NODE_WORK \
  co_vec *Pn = wk->Pn, *T = wk->T, *Tt = wk->Tt, *mn = wk->mn, *Mn = wk->Mn, *PHt = wk->PHt, *TH = wk->TH, \
         *K = wk->K, *E = wk->E;
@NODE@
/* kalman.c's co_kalman_fused for nl <= CO_W lanes: per lane l its Jacobian buffers (Gx[l] ..), innovations e0[l],
   reset tangents res_tan[l], filter state (m[l], M[l], P[l], carried in and out) and rows (we0[l], wE[l]); the
   recorded flags rec, the parameter map Tm, the drift columns, the periodic regressors, cfg and the reset nodes
   common. Lanes past nl repeat lane 0 (not written back). Returns the recorded rows written per lane, or -1 (no
   memory). */
static inline __attribute__((always_inline)) long co_lanes_impl(
    long n, long j0, long nl, int nx, int ne, int npar, int nper, int nt0, int nz, int nt,
    const double* const* Gx, const double* const* Gp, const double* const* Gn, const double* const* Hx,
    const double* const* Hp, const double* const* Qg, const double* rec, const double* const* e0, const double* Tm,
    const long* dcols, const double* per, const double* cfg, long nres, const long* res_node,
    const double* const* res_tan, double* const* m_out, double* const* M_out, double* const* P_out,
    double* const* we0, double* const* wE, const double* const* X, const double* const* Pp, long p_stride,
    const double* U, const double* const* Y, double h, co_jac_node_t jac_node, double* const* Xw,
    double* const* H0w) {
  const double rw = cfg[0], qs = cfg[1], ma = cfg[2], mq = cfg[3], ba = cfg[4], bq = cfg[5];
  const int has_m = cfg[6] != 0.0, has_b = cfg[7] != 0.0;
  const int ig = nx, ib = nx + 2 * has_m;
  const int n_t = nt - nper - npar, sper = n_t, spar = n_t + nper;
  long j, k = 0, rr = 0, l, s;
  int a, b, c, i;
  /* one block: F, G, Q, H, Pi, gpp, hpp, the state (m, M, P), the node's Jacobians and the work arrays */
  const long nblk = MZ * MZ + MZ * MT + MZ * MZ + 2 * MZ + 2 * MT + MZ * MT + 2 * MT + MZ + MZ * MT + MZ * MZ
                    + (MZ * MZ + MZ * MT + MZ * 2 + 2 * MZ + 2 * MT + MZ * MZ)
                    + (MZ * MZ + MZ * MZ + MZ * MZ + MZ + MZ * MT + MZ * 2 + MZ * 2 + MZ * 2 + 2 * MT) + 2 + 2 * MT
                    + MZ + 2;
  co_vec* blk = (co_vec*)aligned_alloc(64, sizeof(co_vec) * nblk);
  co_vec *F, *G, *Q, *H, *Pi, *gpp, *hpp, *m, *M, *P, *gx, *gp, *gn, *hx, *hp, *qg, *we, *wr, *xn, *h0, *q;
  co_work wk;
  if (!blk) return -1;
  q = blk;
  F = q; q += MZ * MZ; G = q; q += MZ * MT; Q = q; q += MZ * MZ; H = q; q += 2 * MZ; Pi = q; q += 2 * MT;
  gpp = q; q += MZ * MT; hpp = q; q += 2 * MT; m = q; q += MZ; M = q; q += MZ * MT; P = q; q += MZ * MZ;
  gx = q; q += MZ * MZ; gp = q; q += MZ * MT; gn = q; q += MZ * 2; hx = q; q += 2 * MZ; hp = q; q += 2 * MT;
  qg = q; q += MZ * MZ;
  wk.Pn = q; q += MZ * MZ; wk.T = q; q += MZ * MZ; wk.Tt = q; q += MZ * MZ; wk.mn = q; q += MZ;
  wk.Mn = q; q += MZ * MT; wk.PHt = q; q += MZ * 2; wk.TH = q; q += MZ * 2; wk.K = q; q += MZ * 2;
  wk.E = q; q += 2 * MT;
  we = q; q += 2; wr = q; q += 2 * MT; xn = q; q += MZ; h0 = q; q += 2;
  for (l = 0; l < CO_W; ++l) {  /* gather the filter state */
    s = l < nl ? l : 0;
    for (a = 0; a < nz; ++a) m[a][l] = m_out[s][a];
    for (a = 0; a < nz * nt; ++a) M[a][l] = M_out[s][a];
    for (a = 0; a < nz * nz; ++a) P[a][l] = P_out[s][a];
  }
  while (rr < nres && res_node[rr] <= j0) ++rr;
  for (j = 0; j < n; ++j) {
    const double o0 = rec[2 * j], o1 = rec[2 * j + 1];
    const double u0 = 1.0 - o0, u1 = 1.0 - o1;
    const int r = o0 != 0.0 || o1 != 0.0;
    co_vec e0l[2] = {CO_B(0.0), CO_B(0.0)};
    if (jac_node) {  /* the node's Jacobians made here, one fit per lane (the model's code on vectors) */
      if (jac_node(j, nl, X, Pp, p_stride, U, Y, rec, h, gx, gp, gn, hx, hp, qg, xn, h0)) { free(blk); return -2; }
      if (Xw)  /* the trajectory made in this pass: the next node's state, this node's noise-free signals */
        for (l = 0; l < nl; ++l) {
          for (a = 0; a < nx; ++a) Xw[l][(j + 1) * nx + a] = xn[a][l];
          H0w[l][2 * j] = h0[0][l]; H0w[l][2 * j + 1] = h0[1][l];
        }
      for (l = 0; l < CO_W && r; ++l) {
        s = l < nl ? l : 0;
        if (Xw) {  /* the innovations of the trajectory just made, as y - h0 of the recorded readings */
          e0l[0][l] = o0 != 0.0 ? Y[s][2 * j] - h0[0][l] : 0.0;
          e0l[1][l] = o1 != 0.0 ? Y[s][2 * j + 1] - h0[1][l] : 0.0;
        } else {
          e0l[0][l] = o0 != 0.0 ? e0[s][2 * k] : 0.0;
          e0l[1][l] = o1 != 0.0 ? e0[s][2 * k + 1] : 0.0;
        }
      }
    } else
    for (l = 0; l < CO_W; ++l) {  /* gather the node's Jacobians */
      s = l < nl ? l : 0;
      const double* g1 = Gx[s] + j * nx * nx;
      const double* g2 = Gp[s] + j * nx * ne;
      const double* g3 = Gn[s] + j * nx * 2;
      const double* g4 = Hx[s] + j * 2 * nx;
      const double* g5 = Hp[s] + j * 2 * ne;
      const double* g6 = Qg[s] + j * nx * nx;
      for (a = 0; a < nx * nx; ++a) { gx[a][l] = g1[a]; qg[a][l] = g6[a]; }
      for (a = 0; a < nx * ne; ++a) gp[a][l] = g2[a];
      for (a = 0; a < nx * 2; ++a) { gn[a][l] = g3[a]; hx[a][l] = g4[a]; }
      for (a = 0; a < 2 * ne; ++a) hp[a][l] = g5[a];
      if (r) {
        e0l[0][l] = o0 != 0.0 ? e0[s][2 * k] : 0.0;
        e0l[1][l] = o1 != 0.0 ? e0[s][2 * k + 1] : 0.0;
      }
    }
@ASSEMBLE@
    if (rr < nres && res_node[rr] == j0 + j + 1) {
      for (a = 0; a < nx; ++a) {
        for (c = 0; c < nz; ++c) { F[a * nz + c] = CO_B(0.0); Q[a * nz + c] = CO_B(0.0); Q[c * nz + a] = CO_B(0.0); }
        for (b = 0; b < nt; ++b) G[a * nt + b] = CO_B(0.0);
        for (c = 0; c < nt0; ++c)
          for (l = 0; l < CO_W; ++l) G[a * nt + nt0 * (rr + 1) + c][l] = res_tan[l < nl ? l : 0][rr * nx * nt0 + a * nt0 + c];
      }
      ++rr;
    }
    if (nres == 0 || rr >= nres)
      co_node_v(nz, nx, nt, nt, nt, F, G, Q, H, Pi, r, e0l, rw, P, m, M, we, wr, 0, &wk);
    else
      co_node_v(nz, nx, nt, nt0 * (int)(rr + 1), n_t, F, G, Q, H, Pi, r, e0l, rw, P, m, M, we, wr, 0, &wk);
    if (r) {
      for (l = 0; l < nl; ++l) {  /* scatter the node's whitened rows */
        double* w1 = we0[l] + 2 * k;
        double* w2 = wE[l] + 2 * k * nt;
        w1[0] = we[0][l]; w1[1] = we[1][l];
        for (b = 0; b < 2 * nt; ++b) w2[b] = wr[b][l];
      }
      ++k;
    }
  }
  for (l = 0; l < nl; ++l) {  /* scatter the filter state */
    for (a = 0; a < nz; ++a) m_out[l][a] = m[a][l];
    for (a = 0; a < nz * nt; ++a) M_out[l][a] = M[a][l];
    for (a = 0; a < nz * nz; ++a) P_out[l][a] = P[a][l];
  }
  free(blk);
  return k;
}

/* One entry per library (CO_UNFUSED: co_kalman_lanes, else co_kalman_fused_lanes), compiled for the model's sizes
   CO_FIX_NX, CO_FIX_NE, CO_FIX_NPAR, CO_FIX_NZ only (another size, or more than MT unknowns, returns -3): one
   instantiation of the loop, 5-8 s of gcc at -O3. The unknowns' count nt is the caller's, at run time: one library per
   model, not one per problem (the stops-only problems add a stop's initial state per stop: second_order_leo's first
   design built 18 of them, 115 s of gcc; nt as a constant was no faster, measured, and the rows are bitwise the
   same). */
#define CO_SIZES_OK (nx == CO_FIX_NX && ne == CO_FIX_NE && npar == CO_FIX_NPAR && nz == CO_FIX_NZ && nt <= MT)
#ifdef CO_UNFUSED
long co_kalman_lanes(long n, long j0, long nl, int nx, int ne, int npar, int nper, int nt0, int nz, int nt,
                     const double* const* Gx, const double* const* Gp, const double* const* Gn,
                     const double* const* Hx, const double* const* Hp, const double* const* Qg, const double* rec,
                     const double* const* e0, const double* Tm, const long* dcols, const double* per,
                     const double* cfg, long nres, const long* res_node, const double* const* res_tan,
                     double* const* m, double* const* M, double* const* P, double* const* we0,
                     double* const* wE) {
  if (!CO_SIZES_OK) return -3;
  return co_lanes_impl(n, j0, nl, CO_FIX_NX, CO_FIX_NE, CO_FIX_NPAR, nper, nt0, CO_FIX_NZ, nt, Gx, Gp, Gn, Hx,
                       Hp, Qg, rec, e0, Tm, dcols, per, cfg, nres, res_node, res_tan, m, M, P, we0, wE,
                       0, 0, 0, 0, 0, 0.0, 0, 0, 0);
}
#else
/* The same with each node's Jacobians made in the loop by jac_node (the model's library: co_jac_node), one fit per
   lane, from the fits' trajectories X (per lane, n x nx), parameters Pp (per lane, p_stride apart per node: 0 for one
   vector), signals Y (per lane, n x 2), the grid's program input U (n x nu) and step h: no Jacobian buffers (each
   lane bitwise its fit's Jacobians). With Xw (the arrays of X, (n + 1) x nx per lane, the first row given) and H0w
   (n x 2 per lane) the trajectory is made in the same pass: each node's state is the one the previous node's sample
   map gave (written into X[l][j + 1]), its noise-free signals go to H0w, and the innovations are y - h0 (e0 unread).
   Returns -2 where the model reported an evaluation error. */
long co_kalman_fused_lanes(long n, long j0, long nl, int nx, int ne, int npar, int nper, int nt0, int nz, int nt,
                           const double* const* X, const double* const* Pp, long p_stride, const double* U,
                           const double* const* Y, double h, const double* rec, const double* const* e0,
                           const double* Tm, const long* dcols, const double* per, const double* cfg, long nres,
                           const long* res_node, const double* const* res_tan, double* const* m, double* const* M,
                           double* const* P, double* const* we0, double* const* wE, void* jac_node,
                           double* const* Xw, double* const* H0w) {
  if (!CO_SIZES_OK) return -3;
  return co_lanes_impl(n, j0, nl, CO_FIX_NX, CO_FIX_NE, CO_FIX_NPAR, nper, nt0, CO_FIX_NZ, nt, 0, 0, 0, 0, 0,
                       0, rec, e0, Tm, dcols, per, cfg, nres, res_node, res_tan, m, M, P, we0, wE, X, Pp, p_stride, U,
                       Y, h, (co_jac_node_t)jac_node, Xw, H0w);
}
#endif
