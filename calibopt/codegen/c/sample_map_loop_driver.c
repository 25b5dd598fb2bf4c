
/* ---- calibopt estimation driver: the reference trajectory and the Jacobians along it ---- */
#include <string.h>
#define CO_NX {nx}
#define CO_NU {nu}

int co_ref_loop(long n, const double* x0, const double* p, long p_stride, const double* U, const double* y,
                const double* r, double h, double* x_out, double* h0_out) {{
  const casadi_real* arg[{ref_arg} + 1];
  casadi_real* res[{ref_res} + 1];
  casadi_int iw[{ref_iw} + 1];
  casadi_real w[{ref_w} + 1];
  long k;
  memcpy(x_out, x0, CO_NX * sizeof(double));
  for (k = 0; k < n; ++k) {{
    arg[0] = x_out + k * CO_NX; arg[1] = p + k * p_stride; arg[2] = U + k * CO_NU; arg[3] = y + 2 * k;
    arg[4] = r + 2 * k;
    arg[5] = &h;
    res[0] = x_out + (k + 1) * CO_NX; res[1] = h0_out + 2 * k;
    if ({ref}(arg, res, iw, w, 0)) return 1;
  }}
  return 0;
}}

int co_jac_loop(long n, const double* x, const double* p, long p_stride, const double* U, const double* y,
                const double* r, double h, double** out) {{
  long k;
  int status = 0;
  static const long sz[8] = {{{sizes}}};
  /* serial: measured on 2 cores, OpenMP threads here made the fits slower (10 Hz hour 0.68 s against 0.60 s;
     the threads' spin-waits compete with the filter and LAPACK that follow) */
  for (k = 0; k < n; ++k) {{
    const casadi_real* arg[{jac_arg} + 1];
    casadi_real* res[{jac_res} + 1];
    casadi_int iw[{jac_iw} + 1];
    casadi_real w[{jac_w} + 1];
    int i;
    arg[0] = x + k * CO_NX; arg[1] = p + k * p_stride; arg[2] = U + k * CO_NU; arg[3] = y + 2 * k;
    arg[4] = r + 2 * k;
    arg[5] = &h;
    for (i = 0; i < 8; ++i) res[i] = out[i] + k * sz[i];
    status |= {jac}(arg, res, iw, w, 0);
  }}
  return status;
}}

/* The same along the trajectory it makes: the state of sample k + 1 is the x_next of sample k (one pass gives
   the reference trajectory and its Jacobians; x0 the state of sample 0). */
int co_jac_seq(long n, const double* x0, const double* p, long p_stride, const double* U, const double* y,
               const double* r, double h, double** out) {{
  static const long sz[8] = {{{sizes}}};
  const casadi_real* arg[{jac_arg} + 1];
  casadi_real* res[{jac_res} + 1];
  casadi_int iw[{jac_iw} + 1];
  casadi_real w[{jac_w} + 1];
  long k;
  int i;
  for (k = 0; k < n; ++k) {{
    arg[0] = k == 0 ? x0 : out[0] + (k - 1) * CO_NX; arg[1] = p + k * p_stride; arg[2] = U + k * CO_NU;
    arg[3] = y + 2 * k; arg[4] = r + 2 * k;
    arg[5] = &h;
    for (i = 0; i < 8; ++i) res[i] = out[i] + k * sz[i];
    if ({jac}(arg, res, iw, w, 0)) return 1;
  }}
  return 0;
}}
