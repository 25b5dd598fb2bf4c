
/* ---- calibopt estimation driver: the sample Jacobians of CO_W samples at once, one per lane, chained RK4 step by
   RK4 step in C (the model's one-step Jacobians lane-wise, their products here: a model too large to expand over the
   whole sample compiles as one step) ---- */
#include <string.h>
#define CO_NX {nx}
#define CO_NE {ne}
#define CO_NP {np}
#define CO_NU {nu}
#define CO_NSUB {nsub}

{chain}
int co_jac_vec(long n, const double* x, const double* p, long p_stride, const double* U, const double* y,
               const double* r, double h, double** out) {{
  static const long sz[8] = {{{sizes}}};
  co_vec ax[CO_NX], ap[CO_NP], au[CO_NU * CO_NSUB], ay[2], ar[2], ah[1], nin[2];
  co_vec h0[2], hx[2 * CO_NX], hp[2 * CO_NE];
  co_vec xk[CO_NX];
  co_vec gx[CO_NX * CO_NX], gp[CO_NX * CO_NE], gn[CO_NX * 2], qg[CO_NX * CO_NX];
  co_vec* res_out[8] = {{xk, h0, hx, hp, gx, gp, gn, qg}};
  const co_vec* sarg[{sig_arg} + 3];
  co_vec* sres[{sig_res} + 3];
  casadi_int iw[{iw} + 1];
  co_vec w[{w} + 1];
  long k, j, l, s;
  int i;
  ah[0] = CO_B(h);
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
    if (co_chain(xk, ap, au, nin, ah, gx, gp, gn, qg, iw, w)) return 1;
    for (l = 0; l < CO_W && k + l < n; ++l)  /* scatter, in the layout of the scalar loops */
      for (i = 0; i < 8; ++i) {{
        double* d = out[i] + (k + l) * sz[i];
        for (j = 0; j < sz[i]; ++j) d[j] = res_out[i][j][l];
      }}
  }}
  return 0;
}}
