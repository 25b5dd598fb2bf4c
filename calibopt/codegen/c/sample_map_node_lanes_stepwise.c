
/* ---- calibopt: the sample Jacobians of one node for several fits at once, one fit per lane, chained RK4 step by
   RK4 step as sample_map_stepwise_driver.c does it (the same operations in the same order) ---- */
#include <stdlib.h>
#include <string.h>
#define CO_NX {nx}
#define CO_NE {ne}
#define CO_NP {np}
#define CO_NU {nu}
#define CO_NSUB {nsub}
{chain}
int co_jac_node(long j, long nl, const double* const* X, const double* const* Pp, long p_stride,
                       const double* U, const double* const* Y, const double* rec, double h, co_vec* gx, co_vec* gp,
                       co_vec* gn, co_vec* hx, co_vec* hp, co_vec* qg, co_vec* oxn, co_vec* oh0) {{
  static __thread co_vec* w = 0;
  static __thread casadi_int* iw = 0;
  co_vec ax[CO_NX], ap[CO_NP], au[CO_NU * CO_NSUB], ay[2], ar[2], ah[1], nin[2], xk[CO_NX];
  co_vec* h0 = oh0;
  const co_vec* sarg[{sig_arg} + 3];
  co_vec* sres[{sig_res} + 3];
  long l, s;
  int i;
  if (!w) {{
    w = (co_vec*)aligned_alloc(64, sizeof(co_vec) * ({w} + 1));
    iw = (casadi_int*)malloc(sizeof(casadi_int) * ({iw} + 1));
    if (!w || !iw) return 1;
  }}
  ah[0] = CO_B(h);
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
  if (co_chain(xk, ap, au, nin, ah, gx, gp, gn, qg, iw, w)) return 1;
  memcpy(oxn, xk, sizeof(xk));  /* the state after the sample */
  return 0;
}}
