r"""
The fixed C text of every generated library: includes, SIMD types, the batch runner.

:mod:`serialdyn_ros.core.codegen` prints a model's kernels between these pieces:

=========================  =======================================================
Text                       What it holds
=========================  =======================================================
``HEADER``                 includes, the vector type ``vd`` (``SD_W`` lanes: 8 with
                           AVX-512, 4 with AVX, else 2), vector sine/cosine, the
                           translation-unit switches ``SD_PART1..3``
``BLOCK_TEMPLATE``         one ``SD_W``-state block of a batch kernel (part 2)
``MASS_GRAVITY_TEMPLATE``  ``sd_mass_gravity*`` and the POSIX-thread runner of
                           ``sd_*_batch`` (part 1)
``TERMS_TEMPLATE``         ``sd_terms`` and ``sd_terms_batch`` (part 3)
``BATCH_TEMPLATE``         both, for a source that is one translation unit
=========================  =======================================================
"""

HEADER = r"""#include <math.h>
#include <stddef.h>
#include <pthread.h>

#if defined(__GNUC__) && !defined(SD_NO_VECTOR)
#define SD_VECTOR 1
#if defined(__AVX512F__)
#define SD_W 8
#elif defined(__AVX__)
#define SD_W 4
#else
#define SD_W 2
#endif
typedef double vd __attribute__((vector_size(SD_W * sizeof(double))));
#define ZV ((vd){0})
#if defined(SD_LIBMVEC) && defined(__GLIBC__) && SD_W == 8
vd _ZGVeN8v_sin(vd);
vd _ZGVeN8v_cos(vd);
#define vsin _ZGVeN8v_sin
#define vcos _ZGVeN8v_cos
#elif defined(SD_LIBMVEC) && defined(__GLIBC__) && SD_W == 4 && defined(__AVX2__)
vd _ZGVdN4v_sin(vd);
vd _ZGVdN4v_cos(vd);
#define vsin _ZGVdN4v_sin
#define vcos _ZGVdN4v_cos
#else
static inline vd vsin(vd x) { vd r; for (int l = 0; l < SD_W; ++l) r[l] = sin(x[l]); return r; }
static inline vd vcos(vd x) { vd r; for (int l = 0; l < SD_W; ++l) r[l] = cos(x[l]); return r; }
#endif
static inline vd vsqrt(vd x) { vd r; for (int l = 0; l < SD_W; ++l) r[l] = sqrt(x[l]); return r; }
static inline vd vpow(vd x, vd y)
{
    vd r;
    for (int l = 0; l < SD_W; ++l) r[l] = pow(x[l], y[l]);
    return r;
}
#else
#define SD_VECTOR 0
#define SD_W 1
#endif

/* SD_PART 1: the small kernels and the thread runner; 2: the SIMD batch kernel;
   3: the per-state terms kernel and its drivers; 0: all in one translation unit. */
#ifndef SD_PART
#define SD_PART 0
#endif
#define SD_PART1 (SD_PART == 0 || SD_PART == 1)
#define SD_PART2 (SD_PART == 0 || SD_PART == 2)
#define SD_PART3 (SD_PART == 0 || SD_PART == 3)

typedef struct {
    long begin, end;
    const double *q, *qd, *qdd, *p;
    double *M, *C, *G, *Kq, *tau;
} sd_job;

void sd_terms_block(long k, const sd_job *j);
int sd_run_jobs(long count, int threads, const sd_job *base, void *(*worker)(void *));
"""

# Part 2: one block of SD_W states through the SIMD kernel (lanes gathered and scattered).
BLOCK_TEMPLATE = r"""
void sd_terms_block(long k, const sd_job *j)
{
    vd q[@N@], qd[@N@], qdd[@N@], M[@NN@], C[@NN@], G[@N@], Kq[@N@], tau[@N@];
    for (int i = 0; i < @N@; ++i)
        for (int l = 0; l < SD_W; ++l) {
            q[i][l] = j->q[(k + l) * @N@ + i];
            qd[i][l] = j->qd[(k + l) * @N@ + i];
            qdd[i][l] = j->qdd ? j->qdd[(k + l) * @N@ + i] : 0.0;
        }
    terms_v(q, qd, j->qdd ? qdd : NULL, j->p, M, C, G, Kq, tau);
    for (int l = 0; l < SD_W; ++l) {
        for (int r = 0; r < @NN@; ++r) {
            j->M[(k + l) * @NN@ + r] = M[r][l];
            j->C[(k + l) * @NN@ + r] = C[r][l];
        }
        for (int r = 0; r < @N@; ++r) {
            j->G[(k + l) * @N@ + r] = G[r][l];
            j->Kq[(k + l) * @N@ + r] = Kq[r][l];
            j->tau[(k + l) * @N@ + r] = tau[r][l];
        }
    }
}
"""

# Part 1: the mass-and-gravity drivers and the thread runner every batch kernel uses.
MASS_GRAVITY_TEMPLATE = r"""
void sd_mass_gravity(const double *q, const double *p, double *o)
{
    mass_gravity(q, p, o, o + @NN@);
}

static void mass_gravity_range(const sd_job *j)
{
    for (long k = j->begin; k < j->end; ++k)
        mass_gravity(j->q + k * @N@, j->p, j->M + k * @NN@, j->G + k * @N@);
}

static void *mass_gravity_worker(void *arg)
{
    mass_gravity_range((const sd_job *)arg);
    return NULL;
}

#define SD_MAX_THREADS 64

/* Run jobs over [0, count) on up to `threads` threads; 0 if all went well. */
int sd_run_jobs(long count, int threads, const sd_job *base, void *(*worker)(void *))
{
    sd_job jobs[SD_MAX_THREADS];
    pthread_t ids[SD_MAX_THREADS];
    int started[SD_MAX_THREADS];
    if (threads > SD_MAX_THREADS) threads = SD_MAX_THREADS;
    if (threads < 1 || count < 64 * (long)threads) threads = 1;
    long chunk = (count + threads - 1) / threads;
    chunk = (chunk + SD_W - 1) / SD_W * SD_W;
    for (int t = 0; t < threads; ++t) {
        jobs[t] = *base;
        jobs[t].begin = t * chunk < count ? t * chunk : count;
        jobs[t].end = (t + 1) * chunk < count ? (t + 1) * chunk : count;
        started[t] = t > 0 && pthread_create(&ids[t], NULL, worker, &jobs[t]) == 0;
    }
    worker(&jobs[0]);
    for (int t = 1; t < threads; ++t) {
        if (started[t])
            pthread_join(ids[t], NULL);
        else
            worker(&jobs[t]);
    }
    return 0;
}

int sd_mass_gravity_batch(long count, int threads, const double *q, const double *p,
                          double *M, double *G)
{
    sd_job base = {0, count, q, NULL, NULL, p, M, NULL, G, NULL, NULL};
    return sd_run_jobs(count, threads, &base, mass_gravity_worker);
}
"""

# Part 3: the per-state terms drivers; states in blocks of SD_W lanes (SIMD), split over
# threads.
TERMS_TEMPLATE = r"""
void sd_terms(const double *q, const double *qd, const double *qdd, const double *p,
              double *o)
{
    terms(q, qd, qdd, p, o, o + @NN@, o + 2 * @NN@, o + 2 * @NN@ + @N@,
          o + 2 * @NN@ + 2 * @N@);
}

static void terms_range(const sd_job *j)
{
    long k = j->begin;
#if SD_VECTOR
    for (; k + SD_W <= j->end; k += SD_W)
        sd_terms_block(k, j);
#endif
    for (; k < j->end; ++k)
        terms(j->q + k * @N@, j->qd + k * @N@, j->qdd ? j->qdd + k * @N@ : NULL, j->p,
              j->M + k * @NN@, j->C + k * @NN@, j->G + k * @N@, j->Kq + k * @N@,
              j->tau + k * @N@);
}

static void *terms_worker(void *arg) { terms_range((const sd_job *)arg); return NULL; }

int sd_terms_batch(long count, int threads, const double *q, const double *qd,
                   const double *qdd, const double *p, double *M, double *C, double *G,
                   double *Kq, double *tau)
{
    sd_job base = {0, count, q, qd, qdd, p, M, C, G, Kq, tau};
    return sd_run_jobs(count, threads, &base, terms_worker);
}
"""

# Both drivers in one translation unit (a source that puts everything in part 1).
BATCH_TEMPLATE = MASS_GRAVITY_TEMPLATE + TERMS_TEMPLATE
