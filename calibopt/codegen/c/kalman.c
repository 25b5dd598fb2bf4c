
/* calibopt: Kalman filter with unknowns entering affinely; whitened innovations (see kalman.py). */
#include <math.h>
#include <string.h>
#define MZ @MAXZ@
#define MT @MAXTH@

/* One node: measurement update (when recorded; writes the whitened row k) and time update of (m, M, P).
   Row-major F (nz x nz), G (nz x nt), Q (nz x nz), H (2 x nz), Pi (2 x nt). Rows nd .. nz-1 of F are diagonal (the
   sensor and gyro error states: F[a][a] their own decay, nothing else in the row): only the first nd rows are
   multiplied out in full (nd = nz takes F as dense). The loops over the unknowns (nt) and over the filter states
   run innermost over contiguous rows, element by element (each element summed in the order of the formula): the
   compiler vectorises them. Only the unknowns' columns [0, na) and [nb, nt) are worked: the columns [na, nb) of
   M, G and Pi are zero (the initial states of the stops not yet reached in the stops-only problem), and the
   whitened row is 0 there (na = nb = nt: every column). */
#define CO_COLS(b, body) do { for (b = 0; b < na; ++b) { body } for (b = nb; b < nt; ++b) { body } } while (0)
static inline __attribute__((always_inline))
void co_node(int nz, int nd, int nt, int na, int nb, const double* Fj, const double* Gj, const double* Qj, const double* Hj,
                    const double* Pij, int recj, const double* e0k, double rw, double* P, double* m, double* M,
                    double* we0k, double* wEk, double* Sk) {
  double Pn[MZ * MZ], T[MZ * MZ], Tt[MZ * MZ], mn[MZ], Mn[MZ * MT], PHt[MZ * 2], TH[MZ * 2], K[MZ * 2], E[2 * MT];
  int a, b, c;
  if (recj) {
    double S00, S01, S11, l11, l21, l22, d, i00, i01, i11, v0, v1, w0, w1;
    for (a = 0; a < nz; ++a)
      for (b = 0; b < 2; ++b) {
        double s = 0.0;
        for (c = 0; c < nz; ++c) s += P[a * nz + c] * Hj[b * nz + c];
        PHt[a * 2 + b] = s;
      }
    S00 = rw; S01 = 0.0; S11 = rw;
    for (c = 0; c < nz; ++c) {
      S00 += Hj[c] * PHt[c * 2];
      S01 += Hj[c] * PHt[c * 2 + 1];
      S11 += Hj[nz + c] * PHt[c * 2 + 1];
    }
    l11 = sqrt(S00); l21 = S01 / l11; l22 = sqrt(S11 - l21 * l21);
    v0 = e0k[0]; v1 = e0k[1];
    for (c = 0; c < nz; ++c) { v0 -= Hj[c] * m[c]; v1 -= Hj[nz + c] * m[c]; }
    /* E = Pi + H M (2 x nt), whitened by L^-1 */
    CO_COLS(b, E[b] = Pij[b]; E[nt + b] = Pij[nt + b];);
    for (c = 0; c < nz; ++c) {
      const double h0 = Hj[c], h1 = Hj[nz + c];
      const double* Mc = M + c * nt;
      CO_COLS(b, E[b] += h0 * Mc[b]; E[nt + b] += h1 * Mc[b];);
    }
    CO_COLS(b, w0 = E[b] / l11; wEk[b] = w0; wEk[nt + b] = (E[nt + b] - l21 * w0) / l22;);
    for (b = na; b < nb; ++b) { wEk[b] = 0.0; wEk[nt + b] = 0.0; }
    w0 = v0 / l11; w1 = (v1 - l21 * w0) / l22;
    we0k[0] = w0; we0k[1] = w1;
    if (Sk) { Sk[0] = S00; Sk[1] = S01; Sk[2] = S01; Sk[3] = S11; }
    d = S00 * S11 - S01 * S01; i00 = S11 / d; i01 = -S01 / d; i11 = S00 / d;
    for (a = 0; a < nz; ++a) {
      const double k0 = PHt[a * 2] * i00 + PHt[a * 2 + 1] * i01, k1 = PHt[a * 2] * i01 + PHt[a * 2 + 1] * i11;
      double* Ma = M + a * nt;
      K[a * 2] = k0;
      K[a * 2 + 1] = k1;
      m[a] += k0 * v0 + k1 * v1;
      CO_COLS(b, Ma[b] -= k0 * E[b] + k1 * E[nt + b];);
    }
    /* Joseph form P = (I - K H) P (I - K H)^T + rw K K^T, by its rank-2 factors: T = P - K (H P) (H P = PHt^T, P
       symmetric), then T (I - K H)^T = T - (T H^T) K^T */
    for (a = 0; a < nz; ++a)
      for (b = 0; b < nz; ++b) T[a * nz + b] = P[a * nz + b] - K[a * 2] * PHt[b * 2] - K[a * 2 + 1] * PHt[b * 2 + 1];
    for (a = 0; a < nz; ++a)
      for (b = 0; b < 2; ++b) {
        double s = 0.0;
        for (c = 0; c < nz; ++c) s += T[a * nz + c] * Hj[b * nz + c];
        TH[a * 2 + b] = s;
      }
    for (a = 0; a < nz; ++a)
      for (b = 0; b < nz; ++b)
        P[a * nz + b] = T[a * nz + b] - TH[a * 2] * K[b * 2] - TH[a * 2 + 1] * K[b * 2 + 1]
                        + rw * (K[a * 2] * K[b * 2] + K[a * 2 + 1] * K[b * 2 + 1]);
  }
  /* time update: m = F m; M = F M + Gam; T = F P; P = F T^T + Q (= F P F^T, P symmetric); the diagonal rows of F
     by their diagonal */
  for (a = 0; a < nd; ++a) {
    const double* Fa = Fj + a * nz;
    double* Mna = Mn + a * nt;
    double* Ta = T + a * nz;
    double s = 0.0;
    for (c = 0; c < nz; ++c) s += Fa[c] * m[c];
    mn[a] = s;
    CO_COLS(b, Mna[b] = Gj[a * nt + b];);
    for (b = 0; b < nz; ++b) Ta[b] = 0.0;
    for (c = 0; c < nz; ++c) {
      const double f = Fa[c];
      const double* Mc = M + c * nt;
      const double* Pc = P + c * nz;
      if (f == 0.0) continue;
      CO_COLS(b, Mna[b] += f * Mc[b];);
      for (b = 0; b < nz; ++b) Ta[b] += f * Pc[b];
    }
  }
  for (a = nd; a < nz; ++a) {
    const double f = Fj[a * nz + a];
    mn[a] = f * m[a];
    CO_COLS(b, Mn[a * nt + b] = Gj[a * nt + b] + f * M[a * nt + b];);
    for (b = 0; b < nz; ++b) T[a * nz + b] = f * P[a * nz + b];
  }
  for (a = 0; a < nz; ++a)
    for (b = 0; b < nz; ++b) Tt[b * nz + a] = T[a * nz + b];
  for (a = 0; a < nd; ++a) {
    const double* Fa = Fj + a * nz;
    double* Pna = Pn + a * nz;
    for (b = 0; b < nz; ++b) Pna[b] = Qj[a * nz + b];
    for (c = 0; c < nz; ++c) {
      const double f = Fa[c];
      const double* Tc = Tt + c * nz;
      if (f == 0.0) continue;
      for (b = 0; b < nz; ++b) Pna[b] += f * Tc[b];
    }
  }
  for (a = nd; a < nz; ++a) {
    const double f = Fj[a * nz + a];
    for (b = 0; b < nz; ++b) Pn[a * nz + b] = Qj[a * nz + b] + f * Tt[a * nz + b];
  }
  memcpy(m, mn, sizeof(double) * nz);
  if (na >= nb) memcpy(M, Mn, sizeof(double) * nz * nt);
  else
    for (a = 0; a < nz; ++a) {  /* the zero columns stay zero */
      memcpy(M + a * nt, Mn + a * nt, sizeof(double) * na);
      memcpy(M + a * nt + nb, Mn + a * nt + nb, sizeof(double) * (nt - nb));
    }
  memcpy(P, Pn, sizeof(double) * nz * nz);
}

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
    memset(F, 0, sizeof(double) * nz * nz);
    memset(G, 0, sizeof(double) * nz * nt);
    memset(Q, 0, sizeof(double) * nz * nz);
    memset(H, 0, sizeof(double) * 2 * nz);
    memset(Pi, 0, sizeof(double) * 2 * nt);
    for (i = 0; i < 2; ++i)
      for (b = 0; b < npar; ++b) {
        double s = 0.0;
        for (c = 0; c < ne; ++c) s += hp[c * 2 + i] * Tm[c * npar + b];
        hpp[i * npar + b] = s;
      }
    for (a = 0; a < nx; ++a)
      for (b = 0; b < npar; ++b) {
        double s = 0.0;
        for (c = 0; c < ne; ++c) s += gp[c * nx + a] * Tm[c * npar + b];
        gpp[a * npar + b] = s;
      }
    for (a = 0; a < nx; ++a) {
      for (c = 0; c < nx; ++c) {
        F[a * nz + c] = gx[c * nx + a] - (o0 * gn[a] * hx[c * 2] + o1 * gn[nx + a] * hx[c * 2 + 1]);
        Q[a * nz + c] = qs * qg[c * nx + a] + rw * (u0 * gn[a] * gn[c] + u1 * gn[nx + a] * gn[nx + c]);
      }
      for (b = 0; b < npar; ++b)
        G[a * nt + spar + b] = gpp[a * npar + b] - (o0 * gn[a] * hpp[b] + o1 * gn[nx + a] * hpp[npar + b]);
    }
    if (nper) {
      const double* pj = per + (j0 + j) * 2 * nper;
      for (b = 0; b < nper; ++b) {
        for (a = 0; a < nx; ++a) G[a * nt + sper + b] = u0 * gn[a] * pj[b] + u1 * gn[nx + a] * pj[nper + b];
        Pi[sper + b] = pj[b];
        Pi[nt + sper + b] = pj[nper + b];
      }
    }
    if (has_m) {
      for (i = 0; i < 2; ++i) {
        for (a = 0; a < nx; ++a) F[a * nz + ig + i] = (i ? u1 : u0) * gn[i * nx + a];
        F[(ig + i) * nz + ig + i] = ma;
        Q[(ig + i) * nz + ig + i] = mq;
        H[i * nz + ig + i] = 1.0;
      }
    }
    if (has_b) {
      for (i = 0; i < 3; ++i) {
        for (a = 0; a < nx; ++a) F[a * nz + ib + i] = gp[dcols[i] * nx + a];
        F[(ib + i) * nz + ib + i] = ba;
        Q[(ib + i) * nz + ib + i] = bq;
      }
    }
    for (i = 0; i < 2; ++i) {
      for (c = 0; c < nx; ++c) H[i * nz + c] = hx[c * 2 + i];
      for (b = 0; b < npar; ++b) Pi[i * nt + spar + b] = hpp[i * npar + b];
    }
    if (r && (o0 == 0.0 || o1 == 0.0)) {  /* one reading: the other's measurement row is zero */
      i = o0 == 0.0 ? 0 : 1;
      memset(H + i * nz, 0, sizeof(double) * nz);
      memset(Pi + i * nt, 0, sizeof(double) * nt);
    }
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
  /* the sizes this library was built for are constants of the loops (unrolled, vectorised) */
  if (nx == CO_FIX_NX && ne == CO_FIX_NE && npar == CO_FIX_NPAR && nz == CO_FIX_NZ && nt == CO_FIX_NT)
    return co_fused_impl(n, j0, CO_FIX_NX, CO_FIX_NE, CO_FIX_NPAR, nper, nt0, CO_FIX_NZ, CO_FIX_NT, Gx, Gp, Gn,
                         Hx, Hp, Qg, rec, e0, Tm, dcols, per, cfg, nres, res_node, res_tan, m, M, P, we0, wE, Sout);
#endif
  return co_fused_impl(n, j0, nx, ne, npar, nper, nt0, nz, nt, Gx, Gp, Gn, Hx, Hp, Qg, rec, e0, Tm, dcols, per,
                       cfg, nres, res_node, res_tan, m, M, P, we0, wE, Sout);
}
