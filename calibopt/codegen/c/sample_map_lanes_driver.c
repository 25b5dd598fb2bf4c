
/* ---- calibopt estimation driver: the reference trajectories of several fits at once, one fit per lane ---- */
/* Lane l (of nl <= CO_W) is one fit on a common grid: its start x0 (nl x nx), parameters p (lane l's block at
   p + l * p_lane, per sample p_stride apart: 0 for one vector), signals y and recorded flags r (n x 2 per lane);
   the program input U (n x nu) and the step h are the grid's, common to every lane. x_out (nl x (n + 1) x nx) and
   h0_out (nl x n x 2): each lane's states and noise-free signals, as co_ref_loop writes one fit's. The lanes past
   nl repeat lane 0 (their results are not written). */
#include <string.h>
int co_ref_lanes(long n, long nl, const double* x0, const double* p, long p_lane, long p_stride, const double* U,
                 const double* y, const double* r, double h, double* x_out, double* h0_out) {{
  co_vec ax[{nx}], ap[{np}], au[{nu}], ay[2], ar[2], ah[1], ox[{nx}], oh[2];
  co_vec* res[{sz_res} + 2] = {{ox, oh}};
  const co_vec* arg[{sz_arg} + 6] = {{ax, ap, au, ay, ar, ah}};
  casadi_int iw[{sz_iw} + 1];
  co_vec w[{sz_w} + 1];
  long k, l, s;
  int j;
  ah[0] = CO_B(h);
  for (l = 0; l < CO_W; ++l) {{
    s = l < nl ? l : 0;
    for (j = 0; j < {nx}; ++j) ax[j][l] = x0[s * {nx} + j];
  }}
  for (l = 0; l < nl; ++l) memcpy(x_out + l * (n + 1) * {nx}, x0 + l * {nx}, {nx} * sizeof(double));
  for (k = 0; k < n; ++k) {{
    for (j = 0; j < {nu}; ++j) au[j] = CO_B(U[k * {nu} + j]);
    for (l = 0; l < CO_W; ++l) {{
      s = l < nl ? l : 0;
      for (j = 0; j < {np}; ++j) ap[j][l] = p[s * p_lane + k * p_stride + j];
      ay[0][l] = y[(s * n + k) * 2]; ay[1][l] = y[(s * n + k) * 2 + 1];
      ar[0][l] = r[(s * n + k) * 2]; ar[1][l] = r[(s * n + k) * 2 + 1];
    }}
    if ({fname}(arg, res, iw, w, 0)) return 1;
    for (l = 0; l < nl; ++l) {{
      double* xo = x_out + (l * (n + 1) + k + 1) * {nx};
      for (j = 0; j < {nx}; ++j) xo[j] = ox[j][l];
      h0_out[(l * n + k) * 2] = oh[0][l]; h0_out[(l * n + k) * 2 + 1] = oh[1][l];
    }}
    memcpy(ax, ox, sizeof(ax));
  }}
  return 0;
}}
