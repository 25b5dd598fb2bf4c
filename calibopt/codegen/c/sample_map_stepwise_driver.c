
/* ---- calibopt estimation driver: the sample Jacobians of CO_W samples at once, one per lane, chained RK4 step by
   RK4 step in C (the model's one-step Jacobians lane-wise, their products here: a model too large to expand over the
   whole sample compiles as one step) ---- */
#include <string.h>
#define CO_NX {nx}
#define CO_NE {ne}
#define CO_NP {np}
#define CO_NU {nu}
#define CO_NSUB {nsub}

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

int co_jac_vec(long n, const double* x, const double* p, long p_stride, const double* U, const double* y,
               const double* r, double h, double** out) {{
  static const long sz[8] = {{{sizes}}};
  co_vec ax[CO_NX], ap[CO_NP], au[CO_NU * CO_NSUB], ay[2], ar[2], ah[1], z3[3], nin[2];
  co_vec h0[2], hx[2 * CO_NX], hp[2 * CO_NE];
  co_vec xk[CO_NX], xn[CO_NX], jx[CO_NX * CO_NX], jp[CO_NX * CO_NE], jn[CO_NX * 2], jg[CO_NX * 3];
  co_vec gx[CO_NX * CO_NX], gp[CO_NX * CO_NE], gn[CO_NX * 2], qg[CO_NX * CO_NX];
  co_vec t[CO_NX * (CO_NX > CO_NE ? CO_NX : CO_NE)];
  co_vec* res_out[8] = {{xk, h0, hx, hp, gx, gp, gn, qg}};
  const co_vec* sarg[{sig_arg} + 3];
  co_vec* sres[{sig_res} + 3];
  const co_vec* targ[{step_arg} + 6];
  co_vec* tres[{step_res} + 5];
  casadi_int iw[{iw} + 1];
  co_vec w[{w} + 1];
  long k, j, l, s;
  int i, a, b, c;
  ah[0] = CO_B(h);
  z3[0] = z3[1] = z3[2] = CO_B(0.0);
  for (k = 0; k < n; k += CO_W) {{
    for (l = 0; l < CO_W; ++l) {{  /* gather: lane l is sample k + l (the last sample again past the end) */
      s = k + l < n ? k + l : n - 1;
      for (j = 0; j < CO_NX; ++j) ax[j][l] = x[s * CO_NX + j];
      for (j = 0; j < CO_NP; ++j) ap[j][l] = p[s * p_stride + j];
      for (j = 0; j < CO_NU * CO_NSUB; ++j) au[j][l] = U[s * CO_NU * CO_NSUB + j];
      ay[0][l] = y[2 * s]; ay[1][l] = y[2 * s + 1]; ar[0][l] = r[2 * s]; ar[1][l] = r[2 * s + 1];
    }}
    /* the noise-free signals at the sample's start (psi = the first step's yaw) and the reading that drove the loop */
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
      if (i == 0) {{  /* Gx = Jx, Gp = Jp, Gn = Jn, Qg = Jg Jg^T */
        memcpy(gx, jx, sizeof(gx));
        memcpy(gp, jp, sizeof(gp));
        memcpy(gn, jn, sizeof(gn));
        for (b = 0; b < CO_NX; ++b)
          for (a = 0; a < CO_NX; ++a) {{
            co_vec v = CO_B(0.0);
            for (c = 0; c < 3; ++c) v += jg[a + c * CO_NX] * jg[b + c * CO_NX];
            qg[a + b * CO_NX] = v;
          }}
      }} else {{  /* Gx = Jx Gx, Gp = Jx Gp + Jp, Gn = Jx Gn + Jn, Qg = Jx Qg Jx^T + Jg Jg^T */
        co_vmm(CO_NX, CO_NX, CO_NX, jx, gx, t);
        memcpy(gx, t, sizeof(gx));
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
      memcpy(xk, xn, sizeof(xk));
    }}
    for (l = 0; l < CO_W && k + l < n; ++l)  /* scatter, in the layout of the scalar loops */
      for (i = 0; i < 8; ++i) {{
        double* d = out[i] + (k + l) * sz[i];
        for (j = 0; j < sz[i]; ++j) d[j] = res_out[i][j][l];
      }}
  }}
  return 0;
}}
