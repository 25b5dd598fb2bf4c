
/* ---- calibopt Monte Carlo driver ---- */
#include <stdint.h>
#include <string.h>
#ifdef _OPENMP
#include <omp.h>
#endif
#define CO_NX {nx}
#define CO_NP {np}
#define CO_NU {nu}
#define CO_NY {ny}
#define CO_MAX_WIN {max_win}
#define CO_SZ_ARG {sz_arg}
#define CO_SZ_RES {sz_res}
#define CO_SZ_IW {sz_iw}
#define CO_SZ_W {sz_w}

typedef struct {{
  double ehs_white, gm_sigma, gm_a, per_roll, per_pitch, ph_roll, ph_pitch, per_n, per_u0, w0, t0;
  double gyro_sigma, bias_gm_sigma, bias_a, bias_rw;
  long m;  /* RK4 steps per EHS sample */
}} co_noise;

static inline uint64_t co_mix(uint64_t z) {{
  z += 0x9E3779B97F4A7C15ull;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}}
/* Two standard normal deviates per lane, a pure function of (key[lane], counter): Box-Muller on two
   hashed uniforms (53-bit). The hashing is integer code, the rest vector math. */
static inline void co_normal2(const uint64_t* key, uint64_t ctr, co_vec* z0, co_vec* z1) {{
  co_vec u1, u2, r;
  uint64_t c1 = co_mix(2 * ctr), c2 = co_mix(2 * ctr + 1);
  int lane;
  for (lane = 0; lane < CO_W; ++lane) {{
    u1[lane] = ((double)(co_mix(key[lane] ^ c1) >> 11) + 0.5) * 0x1.0p-53;
    u2[lane] = ((double)(co_mix(key[lane] ^ c2) >> 11) + 0.5) * 0x1.0p-53;
  }}
  r = co_vsqrt(-2.0 * co_vlog(u1));
  u2 = 6.283185307179586 * u2;
  *z0 = r * co_vcos(u2);
  *z1 = r * co_vsin(u2);
}}
#define CO_STREAM(s) ((uint64_t)(s) << 40)

/* One group of CO_W samples (indices s0 .. s0 + CO_W - 1 of the batch; the last group is padded). */
static int co_group(long s0, long n_samples, long sample_offset, uint64_t seed, long n_steps, double dt,
                    const double* x0, const double* p, const double* u, const co_noise* nz,
                    long n_win, const long* win, long tail_steps, long trace_every,
                    double* win_mean, double* tail_mean, double* x_final, double* trace) {{
  co_vec x[CO_NX], xn[CO_NX], pv[CO_NP], uv[CO_NU], nv[5], y[CO_NY], dtv, wsum[CO_MAX_WIN * 3], tsum[CO_NY];
  co_vec g0, g1, b0, b1, b2;
  const co_vec* arg[CO_SZ_ARG + 1];
  co_vec* res[CO_SZ_RES + 1];
  casadi_int iw[CO_SZ_IW + 1];
  co_vec w[CO_SZ_W + 1];
  uint64_t key[CO_W];
  long k, i, l, j, n_tr = 0, n_trace = trace_every > 0 ? (n_steps + trace_every - 1) / trace_every : 0;
  int lane;
  for (lane = 0; lane < CO_W; ++lane) {{
    long s = s0 + lane < n_samples ? s0 + lane : n_samples - 1;
    key[lane] = co_mix(seed ^ co_mix((uint64_t)(sample_offset + s) + 0x632BE59BD9B4E019ull));
    for (i = 0; i < CO_NX; ++i) x[i][lane] = x0[s * CO_NX + i];
    for (i = 0; i < CO_NP; ++i) pv[i][lane] = p[s * CO_NP + i];
  }}
  dtv = CO_B(dt);
  g0 = g1 = b0 = b1 = b2 = CO_B(0.0);
  for (i = 0; i < 3 * n_win; ++i) wsum[i] = CO_B(0.0);
  for (i = 0; i < CO_NY; ++i) tsum[i] = CO_B(0.0);
  for (i = 0; i < 5; ++i) nv[i] = CO_B(0.0);
  for (k = 0; k < n_steps; ++k) {{
    for (i = 0; i < CO_NU; ++i) uv[i] = CO_B(u[CO_NU * k + i]);
    if (nz) {{
      co_vec z0, z1, z2, z3;
      if (k % nz->m == 0) {{
        long js = k / nz->m;
        double t = nz->t0 + js * nz->m * dt;
        double pr = nz->per_roll * __builtin_cos(nz->per_n * (nz->per_u0 + nz->w0 * t) + nz->ph_roll);
        double pp = nz->per_pitch * __builtin_cos(nz->per_n * (nz->per_u0 + nz->w0 * t) + nz->ph_pitch);
        co_normal2(key, CO_STREAM(0) + js, &z0, &z1);
        if (nz->gm_sigma > 0) {{
          co_normal2(key, CO_STREAM(1) + js, &z2, &z3);
          if (js == 0) {{ g0 = nz->gm_sigma * z2; g1 = nz->gm_sigma * z3; }}
          else {{
            double q = nz->gm_sigma * __builtin_sqrt(1.0 - nz->gm_a * nz->gm_a);
            g0 = nz->gm_a * g0 + q * z2; g1 = nz->gm_a * g1 + q * z3;
          }}
        }}
        nv[0] = nz->ehs_white * z0 + g0 + pr;
        nv[1] = nz->ehs_white * z1 + g1 + pp;
      }}
      if (nz->bias_gm_sigma > 0 || nz->bias_rw > 0) {{
        co_normal2(key, CO_STREAM(3) + 2 * k, &z0, &z1);
        co_normal2(key, CO_STREAM(3) + 2 * k + 1, &z2, &z3);
        if (nz->bias_gm_sigma > 0) {{
          if (k == 0) {{ b0 = nz->bias_gm_sigma * z0; b1 = nz->bias_gm_sigma * z1; b2 = nz->bias_gm_sigma * z2; }}
          else {{
            double q = nz->bias_gm_sigma * __builtin_sqrt(1.0 - nz->bias_a * nz->bias_a);
            b0 = nz->bias_a * b0 + q * z0; b1 = nz->bias_a * b1 + q * z1; b2 = nz->bias_a * b2 + q * z2;
          }}
        }} else if (k > 0) {{
          b0 += nz->bias_rw * z0; b1 += nz->bias_rw * z1; b2 += nz->bias_rw * z2;
        }}
      }}
      nv[2] = b0; nv[3] = b1; nv[4] = b2;
      if (nz->gyro_sigma > 0) {{
        co_normal2(key, CO_STREAM(2) + 2 * k, &z0, &z1);
        co_normal2(key, CO_STREAM(2) + 2 * k + 1, &z2, &z3);
        nv[2] += nz->gyro_sigma * z0; nv[3] += nz->gyro_sigma * z1; nv[4] += nz->gyro_sigma * z2;
      }}
    }}
    arg[0] = x; arg[1] = pv; arg[2] = uv; arg[3] = nv; arg[4] = &dtv;
    res[0] = xn; res[1] = y;
    if ({fname}(arg, res, iw, w, 0)) return 1;
    for (l = 0; l < n_win; ++l)
      if (k >= win[2 * l] && k < win[2 * l + 1])
        for (i = 0; i < 3; ++i) wsum[3 * l + i] += y[3 + i];
    if (k >= n_steps - tail_steps)
      for (i = 0; i < CO_NY; ++i) tsum[i] += y[i];
    if (trace && k % trace_every == 0) {{
      for (lane = 0; lane < CO_W && s0 + lane < n_samples; ++lane)
        for (i = 0; i < CO_NY; ++i) trace[((s0 + lane) * n_trace + n_tr) * CO_NY + i] = y[i][lane];
      ++n_tr;
    }}
    memcpy(x, xn, sizeof(x));
  }}
  for (lane = 0; lane < CO_W && s0 + lane < n_samples; ++lane) {{
    long s = s0 + lane;
    for (i = 0; i < CO_NX; ++i) x_final[s * CO_NX + i] = x[i][lane];
    for (i = 0; i < CO_NY; ++i) tail_mean[s * CO_NY + i] = tail_steps > 0 ? tsum[i][lane] / tail_steps : 0.0;
    for (l = 0; l < n_win; ++l)
      for (j = 0; j < 3; ++j)
        win_mean[(s * n_win + l) * 3 + j] = wsum[3 * l + j][lane] / (double)(win[2 * l + 1] - win[2 * l]);
  }}
  return 0;
}}

int calibopt_mc(long n_samples, long sample_offset, unsigned long long seed, long n_steps, double dt,
                const double* x0, const double* p, const double* u, const co_noise* nz, long n_win,
                const long* win, long tail_steps, long trace_every, double* win_mean, double* tail_mean,
                double* x_final, double* trace, int n_threads) {{
  long n_groups = (n_samples + CO_W - 1) / CO_W, gi;
  int status = 0;
#ifdef _OPENMP
  if (n_threads > 0) omp_set_num_threads(n_threads);
#pragma omp parallel for schedule(dynamic, 1) reduction(|:status)
#endif
  for (gi = 0; gi < n_groups; ++gi)
    status |= co_group(gi * CO_W, n_samples, sample_offset, (uint64_t)seed, n_steps, dt, x0, p, u, nz, n_win,
                       win, tail_steps, trace_every, win_mean, tail_mean, x_final, trace);
  return status;
}}
