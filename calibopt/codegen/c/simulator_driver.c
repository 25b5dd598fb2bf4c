
/* ---- calibopt driver: loop over time steps and over samples ---- */
#include <string.h>
#ifdef _OPENMP
#include <omp.h>
#endif
#define CO_NX {nx}
#define CO_NP {np}
#define CO_NU {nu}
#define CO_NN {nn}
#define CO_NY {ny}
#define CO_SZ_ARG {sz_arg}
#define CO_SZ_RES {sz_res}
#define CO_SZ_IW {sz_iw}
#define CO_SZ_W {sz_w}

/* Integrate n_steps RK4 steps; keep y every `decim` steps (from step 0) and the final state. */
int calibopt_run(long n_steps, long decim, double dt, const double* x0, const double* p,
                 const double* u, const double* noise, double* y_out, double* x_final) {{
  double x[CO_NX], xn[CO_NX], y[CO_NY], zero_noise[CO_NN];
  const casadi_real* arg[CO_SZ_ARG + 1];
  casadi_real* res[CO_SZ_RES + 1];
  casadi_int iw[CO_SZ_IW + 1];
  casadi_real w[CO_SZ_W + 1];
  long k, k_out = 0;
  memset(zero_noise, 0, sizeof(zero_noise));
  memcpy(x, x0, sizeof(x));
  for (k = 0; k < n_steps; ++k) {{
    arg[0] = x; arg[1] = p; arg[2] = u + k * CO_NU;
    arg[3] = noise ? noise + k * CO_NN : zero_noise; arg[4] = &dt;
    res[0] = xn; res[1] = y;
    if ({fname}(arg, res, iw, w, 0)) return 1;
    if (k % decim == 0) {{ memcpy(y_out + k_out * CO_NY, y, sizeof(y)); ++k_out; }}
    memcpy(x, xn, sizeof(x));
  }}
  memcpy(x_final, x, sizeof(x));
  return 0;
}}

/* Independent samples (own x0, p, noise; shared program u), threaded over samples. */
int calibopt_run_batch(long n_samples, long n_steps, long decim, double dt, const double* x0,
                       const double* p, const double* u, const double* noise, double* y_out,
                       double* x_final, int n_threads) {{
  long s, n_out = (n_steps + decim - 1) / decim;
  int status = 0;
#ifdef _OPENMP
  if (n_threads > 0) omp_set_num_threads(n_threads);
#pragma omp parallel for schedule(dynamic, 1) reduction(|:status)
#endif
  for (s = 0; s < n_samples; ++s) {{
    status |= calibopt_run(n_steps, decim, dt, x0 + s * CO_NX, p + s * CO_NP, u,
                           noise ? noise + s * n_steps * CO_NN : 0,
                           y_out + s * n_out * CO_NY, x_final + s * CO_NX);
  }}
  return status;
}}
