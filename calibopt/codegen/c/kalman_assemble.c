
/* calibopt: one node's transition, input, process-noise and measurement matrices (F, G, Q, H, Pi) from its sample
   Jacobians (gx, gp, gn, hx, hp, qg) and the recorded flags (o0, o1), as innovation_rows assembles them in numpy:
   text included in the node loops of kalman.c (CO_T double) and kalman_lanes.c (CO_T a vector, one fit per lane). */
    memset(F, 0, sizeof(CO_T) * nz * nz);
    memset(G, 0, sizeof(CO_T) * nz * nt);
    memset(Q, 0, sizeof(CO_T) * nz * nz);
    memset(H, 0, sizeof(CO_T) * 2 * nz);
    memset(Pi, 0, sizeof(CO_T) * 2 * nt);
    for (i = 0; i < 2; ++i)
      for (b = 0; b < npar; ++b) {
        CO_T sum = CO_ZERO;
        for (c = 0; c < ne; ++c) sum += hp[c * 2 + i] * Tm[c * npar + b];
        hpp[i * npar + b] = sum;
      }
    for (a = 0; a < nx; ++a)
      for (b = 0; b < npar; ++b) {
        CO_T sum = CO_ZERO;
        for (c = 0; c < ne; ++c) sum += gp[c * nx + a] * Tm[c * npar + b];
        gpp[a * npar + b] = sum;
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
        Pi[sper + b] = CO_SPLAT(pj[b]);
        Pi[nt + sper + b] = CO_SPLAT(pj[nper + b]);
      }
    }
    if (has_m) {
      for (i = 0; i < 2; ++i) {
        for (a = 0; a < nx; ++a) F[a * nz + ig + i] = (i ? u1 : u0) * gn[i * nx + a];
        F[(ig + i) * nz + ig + i] = CO_SPLAT(ma);
        Q[(ig + i) * nz + ig + i] = CO_SPLAT(mq);
        H[i * nz + ig + i] = CO_SPLAT(1.0);
      }
    }
    if (has_b) {
      for (i = 0; i < 3; ++i) {
        for (a = 0; a < nx; ++a) F[a * nz + ib + i] = gp[dcols[i] * nx + a];
        F[(ib + i) * nz + ib + i] = CO_SPLAT(ba);
        Q[(ib + i) * nz + ib + i] = CO_SPLAT(bq);
      }
    }
    for (i = 0; i < 2; ++i) {
      for (c = 0; c < nx; ++c) H[i * nz + c] = hx[c * 2 + i];
      for (b = 0; b < npar; ++b) Pi[i * nt + spar + b] = hpp[i * npar + b];
    }
    if (r && (o0 == 0.0 || o1 == 0.0)) {  /* one reading: the other's measurement row is zero */
      i = o0 == 0.0 ? 0 : 1;
      memset(H + i * nz, 0, sizeof(CO_T) * nz);
      memset(Pi + i * nt, 0, sizeof(CO_T) * nt);
    }
