
/* ---- calibopt: the sample Jacobians of one node for several fits at once, one fit per lane, chained RK4 step by
   RK4 step as sample_map_stepwise_driver.c does it (the same operations in the same order) ---- */
#include <stdlib.h>
#include <string.h>
#define CO_NX {nx}
#define CO_NE {ne}
#define CO_NP {np}
#define CO_NU {nu}
#define CO_NSUB {nsub}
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

int co_jac_node(long j, long nl, const double* const* X, const double* const* Pp, long p_stride,
                       const double* U, const double* const* Y, const double* rec, double h, co_vec* gx, co_vec* gp,
                       co_vec* gn, co_vec* hx, co_vec* hp, co_vec* qg) {{
  static __thread co_vec* w = 0;
  static __thread casadi_int* iw = 0;
  co_vec ax[CO_NX], ap[CO_NP], au[CO_NU * CO_NSUB], ay[2], ar[2], ah[1], z3[3], nin[2], h0[2];
  co_vec xk[CO_NX], xn[CO_NX], jx[CO_NX * CO_NX], jp[CO_NX * CO_NE], jn[CO_NX * 2], jg[CO_NX * 3];
  co_vec t[CO_NX * (CO_NX > CO_NE ? CO_NX : CO_NE)];
  const co_vec* sarg[{sig_arg} + 3];
  co_vec* sres[{sig_res} + 3];
  const co_vec* targ[{step_arg} + 6];
  co_vec* tres[{step_res} + 5];
  long l, s;
  int i, a, b, c, q;
  if (!w) {{
    w = (co_vec*)aligned_alloc(64, sizeof(co_vec) * ({w} + 1));
    iw = (casadi_int*)malloc(sizeof(casadi_int) * ({iw} + 1));
    if (!w || !iw) return 1;
  }}
  ah[0] = CO_B(h);
  z3[0] = z3[1] = z3[2] = CO_B(0.0);
  for (i = 0; i < CO_NU * CO_NSUB; ++i) au[i] = CO_B(U[j * CO_NU * CO_NSUB + i]);
  ar[0] = CO_B(rec[2 * j]); ar[1] = CO_B(rec[2 * j + 1]);
  for (l = 0; l < CO_W; ++l) {{
    s = l < nl ? l : 0;
    for (i = 0; i < CO_NX; ++i) ax[i][l] = X[s][j * CO_NX + i];
    for (i = 0; i < CO_NP; ++i) ap[i][l] = Pp[s][j * p_stride + i];
    ay[0][l] = Y[s][2 * j]; ay[1][l] = Y[s][2 * j + 1];
  }}
  sarg[0] = ax; sarg[1] = ap; sarg[2] = au;
  sres[0] = h0; sres[1] = hx; sres[2] = hp;
  if ({sig}(sarg, sres, iw, w, 0)) return 1;
  nin[0] = ar[0] * (ay[0] - h0[0]);
  nin[1] = ar[1] * (ay[1] - h0[1]);
  memcpy(xk, ax, sizeof(xk));
  for (i = 0; i < CO_NSUB; ++i) {{
    targ[0] = xk; targ[1] = ap; targ[2] = au + CO_NU * i; targ[3] = nin; targ[4] = z3; targ[5] = ah;
    tres[0] = xn; tres[1] = jx; tres[2] = jp; tres[3] = jn; tres[4] = jg;
    if ({step}(targ, tres, iw, w, 0)) return 1;
    if (i == 0) {{
      memcpy(gx, jx, sizeof(co_vec) * CO_NX * CO_NX);
      memcpy(gp, jp, sizeof(co_vec) * CO_NX * CO_NE);
      memcpy(gn, jn, sizeof(co_vec) * CO_NX * 2);
      for (b = 0; b < CO_NX; ++b)
        for (a = 0; a < CO_NX; ++a) {{
          co_vec v = CO_B(0.0);
          for (c = 0; c < 3; ++c) v += jg[a + c * CO_NX] * jg[b + c * CO_NX];
          qg[a + b * CO_NX] = v;
        }}
    }} else {{
      co_vmm(CO_NX, CO_NX, CO_NX, jx, gx, t);
      memcpy(gx, t, sizeof(co_vec) * CO_NX * CO_NX);
      co_vmm(CO_NX, CO_NX, CO_NE, jx, gp, t);
      for (q = 0; q < CO_NX * CO_NE; ++q) gp[q] = t[q] + jp[q];
      co_vmm(CO_NX, CO_NX, 2, jx, gn, t);
      for (q = 0; q < CO_NX * 2; ++q) gn[q] = t[q] + jn[q];
      co_vmm(CO_NX, CO_NX, CO_NX, jx, qg, t);
      for (b = 0; b < CO_NX; ++b)
        for (a = 0; a < CO_NX; ++a) {{
          co_vec v = CO_B(0.0);
          for (c = 0; c < CO_NX; ++c) v += t[a + c * CO_NX] * jx[b + c * CO_NX];
          for (c = 0; c < 3; ++c) v += jg[a + c * CO_NX] * jg[b + c * CO_NX];
          qg[a + b * CO_NX] = v;
        }}
    }}
    memcpy(xk, xn, sizeof(xk));
  }}
  return 0;
}}
