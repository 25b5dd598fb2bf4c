
/* ---- calibopt estimation driver: the sample Jacobians of CO_W samples at once, one per lane ---- */
#include <string.h>
int co_jac_vec(long n, const double* x, const double* p, long p_stride, const double* U, const double* y,
               const double* r, double h, double** out) {{
  static const long sz[8] = {{{sizes}}};
  co_vec ax[{nx}], ap[{np}], au[{nu}], ay[2], ar[2], ah[1];
  co_vec o0[{s0}], o1[{s1}], o2[{s2}], o3[{s3}], o4[{s4}], o5[{s5}], o6[{s6}], o7[{s7}];
  co_vec* res[{sz_res} + 8] = {{o0, o1, o2, o3, o4, o5, o6, o7}};
  const co_vec* arg[{sz_arg} + 6] = {{ax, ap, au, ay, ar, ah}};
  casadi_int iw[{sz_iw} + 1];
  co_vec w[{sz_w} + 1];
  long k, j, l, s;
  int i;
  ah[0] = CO_B(h);
  for (k = 0; k < n; k += CO_W) {{
    for (l = 0; l < CO_W; ++l) {{  /* gather: lane l is sample k + l (the last sample again past the end) */
      s = k + l < n ? k + l : n - 1;
      for (j = 0; j < {nx}; ++j) ax[j][l] = x[s * {nx} + j];
      for (j = 0; j < {np}; ++j) ap[j][l] = p[s * p_stride + j];
      for (j = 0; j < {nu}; ++j) au[j][l] = U[s * {nu} + j];
      ay[0][l] = y[2 * s]; ay[1][l] = y[2 * s + 1]; ar[0][l] = r[2 * s]; ar[1][l] = r[2 * s + 1];
    }}
    if ({fname}(arg, res, iw, w, 0)) return 1;
    for (l = 0; l < CO_W && k + l < n; ++l)  /* scatter, in the layout of the scalar loops */
      for (i = 0; i < 8; ++i) {{
        double* d = out[i] + (k + l) * sz[i];
        for (j = 0; j < sz[i]; ++j) d[j] = res[i][j][l];
      }}
  }}
  return 0;
}}
