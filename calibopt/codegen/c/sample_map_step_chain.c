
/* ---- calibopt: a sample's Jacobians chained RK4 step by RK4 step, on vectors (one evaluation per lane: samples in
   sample_map_stepwise_driver.c, fits in sample_map_node_lanes_stepwise.c); a str.format template (CO_NX, CO_NE,
   CO_NSUB defined by the includer) ---- */
/* C = A B (column-major; A m x k, B k x n) */
static inline __attribute__((always_inline)) void co_vmm(int m, int k, int n, const co_vec* A, const co_vec* B,
                                                         co_vec* C) {{
  int i, j, l;
  for (j = 0; j < n; ++j)
    for (i = 0; i < m; ++i) {{
      co_vec s = CO_B(0.0);
      for (l = 0; l < k; ++l) s += A[i + l * m] * B[l + j * k];
      C[i + j * m] = s;
    }}
}}

/* From the state xk at the sample's start (overwritten: the state after it), the parameters ap, the sub-steps'
   program input au, the reading that drove the loop nin: Gx = J_n ... J_1, Gp, Gn and Qg = sum Jg Jg^T carried
   through the later steps. Nonzero where the model reported an evaluation error. */
static inline __attribute__((always_inline)) int co_chain(co_vec* xk, const co_vec* ap, const co_vec* au,
                                                          const co_vec* nin, const co_vec* ah, co_vec* gx,
                                                          co_vec* gp, co_vec* gn, co_vec* qg, casadi_int* iw,
                                                          co_vec* w) {{
  co_vec xn[CO_NX], jx[CO_NX * CO_NX], jp[CO_NX * CO_NE], jn[CO_NX * 2], jg[CO_NX * 3], z3[3];
  co_vec t[CO_NX * (CO_NX > CO_NE ? CO_NX : CO_NE)];
  const co_vec* targ[{step_arg} + 6];
  co_vec* tres[{step_res} + 5];
  int i, j, a, b, c;
  z3[0] = z3[1] = z3[2] = CO_B(0.0);
  for (i = 0; i < CO_NSUB; ++i) {{
    targ[0] = xk; targ[1] = ap; targ[2] = au + CO_NU * i; targ[3] = nin; targ[4] = z3; targ[5] = ah;
    tres[0] = xn; tres[1] = jx; tres[2] = jp; tres[3] = jn; tres[4] = jg;
    if ({step}(targ, tres, iw, w, 0)) return 1;
    if (i == 0) {{  /* Gx = Jx, Gp = Jp, Gn = Jn, Qg = Jg Jg^T */
      memcpy(gx, jx, sizeof(co_vec) * CO_NX * CO_NX);
      memcpy(gp, jp, sizeof(co_vec) * CO_NX * CO_NE);
      memcpy(gn, jn, sizeof(co_vec) * CO_NX * 2);
      for (b = 0; b < CO_NX; ++b)
        for (a = 0; a < CO_NX; ++a) {{
          co_vec v = CO_B(0.0);
          for (c = 0; c < 3; ++c) v += jg[a + c * CO_NX] * jg[b + c * CO_NX];
          qg[a + b * CO_NX] = v;
        }}
    }} else {{  /* Gx = Jx Gx, Gp = Jx Gp + Jp, Gn = Jx Gn + Jn, Qg = Jx Qg Jx^T + Jg Jg^T */
      co_vmm(CO_NX, CO_NX, CO_NX, jx, gx, t);
      memcpy(gx, t, sizeof(co_vec) * CO_NX * CO_NX);
      co_vmm(CO_NX, CO_NX, CO_NE, jx, gp, t);
      for (j = 0; j < CO_NX * CO_NE; ++j) gp[j] = t[j] + jp[j];
      co_vmm(CO_NX, CO_NX, 2, jx, gn, t);
      for (j = 0; j < CO_NX * 2; ++j) gn[j] = t[j] + jn[j];
      co_vmm(CO_NX, CO_NX, CO_NX, jx, qg, t);
      for (b = 0; b < CO_NX; ++b)
        for (a = 0; a < CO_NX; ++a) {{
          co_vec v = CO_B(0.0);
          for (c = 0; c < CO_NX; ++c) v += t[a + c * CO_NX] * jx[b + c * CO_NX];
          for (c = 0; c < 3; ++c) v += jg[a + c * CO_NX] * jg[b + c * CO_NX];
          qg[a + b * CO_NX] = v;
        }}
    }}
    memcpy(xk, xn, sizeof(co_vec) * CO_NX);
  }}
  return 0;
}}
