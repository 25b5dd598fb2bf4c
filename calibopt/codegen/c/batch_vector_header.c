
/* ---- calibopt: casadi_real is a vector of CO_W doubles (one Monte Carlo sample per lane) ---- */
#define CO_W {w}
#define CO_MVEC {mvec}
typedef double co_vec __attribute__((vector_size(8 * CO_W)));
#define CO_B(c) (((co_vec){{0}}) + (c))
#define CO_LANEWISE1(name, f) static inline co_vec name(co_vec x) {{ co_vec r; int i; \
  for (i = 0; i < CO_W; ++i) r[i] = f(x[i]); return r; }}
#if CO_MVEC == 8  /* glibc's libmvec, AVX-512: 8 lanes per call (its names: _ZGVeN8v_sin, _ZGVeN8vv_atan2) */
#define CO_MV1(f) _ZGVeN8v_##f
#define CO_MV2(f) _ZGVeN8vv_##f
#elif CO_MVEC == 4  /* libmvec, AVX2: 4 lanes per call */
#define CO_MV1(f) _ZGVdN4v_##f
#define CO_MV2(f) _ZGVdN4vv_##f
#endif
#ifdef CO_MV1
extern co_vec CO_MV1(sin)(co_vec); extern co_vec CO_MV1(cos)(co_vec); extern co_vec CO_MV1(asin)(co_vec);
extern co_vec CO_MV1(acos)(co_vec); extern co_vec CO_MV1(tan)(co_vec); extern co_vec CO_MV1(exp)(co_vec);
extern co_vec CO_MV1(log)(co_vec); extern co_vec CO_MV2(atan2)(co_vec, co_vec);
#define co_vsin CO_MV1(sin)
#define co_vcos CO_MV1(cos)
#define co_vasin CO_MV1(asin)
#define co_vacos CO_MV1(acos)
#define co_vtan CO_MV1(tan)
#define co_vexp CO_MV1(exp)
#define co_vlog CO_MV1(log)
#define co_vatan2 CO_MV2(atan2)
#else  /* portable: libm per lane */
CO_LANEWISE1(co_vsin, __builtin_sin)
CO_LANEWISE1(co_vcos, __builtin_cos)
CO_LANEWISE1(co_vasin, __builtin_asin)
CO_LANEWISE1(co_vacos, __builtin_acos)
CO_LANEWISE1(co_vtan, __builtin_tan)
CO_LANEWISE1(co_vexp, __builtin_exp)
CO_LANEWISE1(co_vlog, __builtin_log)
static inline co_vec co_vatan2(co_vec y, co_vec x) {{ co_vec r; int i;
  for (i = 0; i < CO_W; ++i) r[i] = __builtin_atan2(y[i], x[i]); return r; }}
#endif
CO_LANEWISE1(co_vsqrt, __builtin_sqrt)
CO_LANEWISE1(co_vfabs, __builtin_fabs)
#define sin(x) co_vsin(x)
#define cos(x) co_vcos(x)
#define asin(x) co_vasin(x)
#define acos(x) co_vacos(x)
#define sqrt(x) co_vsqrt(x)
#define fabs(x) co_vfabs(x)
#define tan(x) co_vtan(x)
#define exp(x) co_vexp(x)
#define log(x) co_vlog(x)
#define atan2(y, x) co_vatan2(y, x)
