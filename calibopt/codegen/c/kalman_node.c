
/* calibopt: one node of the Kalman filter with unknowns entering affinely (kalman.c, one fit; kalman_lanes.c, one fit
   per SIMD lane): the includer defines CO_T (double, or a vector of doubles), CO_ZERO, CO_SPLAT(x), CO_SQRT(x),
   CO_IS_ZERO(f) (true where f is zero in every lane), CO_NODE_NAME, CO_NODE_PARAMS (its extra parameters, with a
   leading comma, or nothing) and CO_NODE_WORK (its work arrays). */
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
void CO_NODE_NAME(int nz, int nd, int nt, int na, int nb, const CO_T* Fj, const CO_T* Gj, const CO_T* Qj,
                  const CO_T* Hj, const CO_T* Pij, int recj, const CO_T* e0k, double rw, CO_T* P, CO_T* m, CO_T* M,
                  CO_T* we0k, CO_T* wEk, CO_T* Sk CO_NODE_PARAMS) {
  CO_NODE_WORK
  int a, b, c;
  if (recj) {
    CO_T S00, S01, S11, l11, l21, l22, d, i00, i01, i11, v0, v1, w0, w1;
    for (a = 0; a < nz; ++a)
      for (b = 0; b < 2; ++b) {
        CO_T s = CO_ZERO;
        for (c = 0; c < nz; ++c) s += P[a * nz + c] * Hj[b * nz + c];
        PHt[a * 2 + b] = s;
      }
    S00 = CO_SPLAT(rw); S01 = CO_ZERO; S11 = CO_SPLAT(rw);
    for (c = 0; c < nz; ++c) {
      S00 += Hj[c] * PHt[c * 2];
      S01 += Hj[c] * PHt[c * 2 + 1];
      S11 += Hj[nz + c] * PHt[c * 2 + 1];
    }
    l11 = CO_SQRT(S00); l21 = S01 / l11; l22 = CO_SQRT(S11 - l21 * l21);
    v0 = e0k[0]; v1 = e0k[1];
    for (c = 0; c < nz; ++c) { v0 -= Hj[c] * m[c]; v1 -= Hj[nz + c] * m[c]; }
    /* E = Pi + H M (2 x nt), whitened by L^-1 */
    CO_COLS(b, E[b] = Pij[b]; E[nt + b] = Pij[nt + b];);
    for (c = 0; c < nz; ++c) {
      const CO_T h0 = Hj[c], h1 = Hj[nz + c];
      const CO_T* Mc = M + c * nt;
      CO_COLS(b, E[b] += h0 * Mc[b]; E[nt + b] += h1 * Mc[b];);
    }
    CO_COLS(b, w0 = E[b] / l11; wEk[b] = w0; wEk[nt + b] = (E[nt + b] - l21 * w0) / l22;);
    for (b = na; b < nb; ++b) { wEk[b] = CO_ZERO; wEk[nt + b] = CO_ZERO; }
    w0 = v0 / l11; w1 = (v1 - l21 * w0) / l22;
    we0k[0] = w0; we0k[1] = w1;
    if (Sk) { Sk[0] = S00; Sk[1] = S01; Sk[2] = S01; Sk[3] = S11; }
    d = S00 * S11 - S01 * S01; i00 = S11 / d; i01 = -S01 / d; i11 = S00 / d;
    for (a = 0; a < nz; ++a) {
      const CO_T k0 = PHt[a * 2] * i00 + PHt[a * 2 + 1] * i01, k1 = PHt[a * 2] * i01 + PHt[a * 2 + 1] * i11;
      CO_T* Ma = M + a * nt;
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
        CO_T s = CO_ZERO;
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
    const CO_T* Fa = Fj + a * nz;
    CO_T* Mna = Mn + a * nt;
    CO_T* Ta = T + a * nz;
    CO_T s = CO_ZERO;
    for (c = 0; c < nz; ++c) s += Fa[c] * m[c];
    mn[a] = s;
    CO_COLS(b, Mna[b] = Gj[a * nt + b];);
    for (b = 0; b < nz; ++b) Ta[b] = CO_ZERO;
    for (c = 0; c < nz; ++c) {
      const CO_T f = Fa[c];
      const CO_T* Mc = M + c * nt;
      const CO_T* Pc = P + c * nz;
      if (CO_IS_ZERO(f)) continue;
      CO_COLS(b, Mna[b] += f * Mc[b];);
      for (b = 0; b < nz; ++b) Ta[b] += f * Pc[b];
    }
  }
  for (a = nd; a < nz; ++a) {
    const CO_T f = Fj[a * nz + a];
    mn[a] = f * m[a];
    CO_COLS(b, Mn[a * nt + b] = Gj[a * nt + b] + f * M[a * nt + b];);
    for (b = 0; b < nz; ++b) T[a * nz + b] = f * P[a * nz + b];
  }
  for (a = 0; a < nz; ++a)
    for (b = 0; b < nz; ++b) Tt[b * nz + a] = T[a * nz + b];
  for (a = 0; a < nd; ++a) {
    const CO_T* Fa = Fj + a * nz;
    CO_T* Pna = Pn + a * nz;
    for (b = 0; b < nz; ++b) Pna[b] = Qj[a * nz + b];
    for (c = 0; c < nz; ++c) {
      const CO_T f = Fa[c];
      const CO_T* Tc = Tt + c * nz;
      if (CO_IS_ZERO(f)) continue;
      for (b = 0; b < nz; ++b) Pna[b] += f * Tc[b];
    }
  }
  for (a = nd; a < nz; ++a) {
    const CO_T f = Fj[a * nz + a];
    for (b = 0; b < nz; ++b) Pn[a * nz + b] = Qj[a * nz + b] + f * Tt[a * nz + b];
  }
  memcpy(m, mn, sizeof(CO_T) * nz);
  if (na >= nb) memcpy(M, Mn, sizeof(CO_T) * nz * nt);
  else
    for (a = 0; a < nz; ++a) {  /* the zero columns stay zero */
      memcpy(M + a * nt, Mn + a * nt, sizeof(CO_T) * na);
      memcpy(M + a * nt + nb, Mn + a * nt + nb, sizeof(CO_T) * (nt - nb));
    }
  memcpy(P, Pn, sizeof(CO_T) * nz * nz);
}

