
/* ---- calibopt: the sample Jacobians of one node for several fits at once, one fit per lane (the Kalman filter's
   fused loop, co_kalman_fused_lanes in kalman_lanes.c): lane l is fit l's sample j (the program input and the recorded flags
   the grid's, common); outputs in the generated code's layout (column-major), as vectors, with the state after the
   sample oxn and the noise-free signals oh0 ---- */
#include <stdlib.h>
int co_jac_node(long j, long nl, const double* const* X, const double* const* Pp, long p_stride,
                       const double* U, const double* const* Y, const double* rec, double h, co_vec* gx, co_vec* gp,
                       co_vec* gn, co_vec* hx, co_vec* hp, co_vec* qg, co_vec* oxn, co_vec* oh0) {{
  static __thread co_vec* w = 0;
  static __thread casadi_int* iw = 0;
  co_vec ax[{nx}], ap[{np}], au[{nu}], ay[2], ar[2], ah[1];
  co_vec* res[{sz_res} + 8] = {{oxn, oh0, hx, hp, gx, gp, gn, qg}};
  const co_vec* arg[{sz_arg} + 6] = {{ax, ap, au, ay, ar, ah}};
  long l, s;
  int i;
  if (!w) {{
    w = (co_vec*)aligned_alloc(64, sizeof(co_vec) * ({sz_w} + 1));
    iw = (casadi_int*)malloc(sizeof(casadi_int) * ({sz_iw} + 1));
    if (!w || !iw) return 1;
  }}
  ah[0] = CO_B(h);
  for (i = 0; i < {nu}; ++i) au[i] = CO_B(U[j * {nu} + i]);
  ar[0] = CO_B(rec[2 * j]); ar[1] = CO_B(rec[2 * j + 1]);
  for (l = 0; l < CO_W; ++l) {{
    s = l < nl ? l : 0;
    for (i = 0; i < {nx}; ++i) ax[i][l] = X[s][j * {nx} + i];
    for (i = 0; i < {np}; ++i) ap[i][l] = Pp[s][j * p_stride + i];
    ay[0][l] = Y[s][2 * j]; ay[1][l] = Y[s][2 * j + 1];
  }}
  return {fname}(arg, res, iw, w, 0);
}}
