/* The benchmark workload in C: a yardstick for what the machine can do.
 *
 * Classical PD on the book's two-link arm (m1 = m2 = a1 = a2 = 1, g = 9.8) tracking
 * q_d = 0.1 (sin wt, cos wt), w = pi, from x0 = (0.1, 0, 0, 0); RK4 at dt with the torque
 * held over each step; cost = mean over the steps of e1^2 + e2^2 (experiments/numpy_reference.py).
 * Float32, structure of arrays, the reference tabulated once per step, the batch split over
 * OpenMP threads and run in blocks that stay in L1, the inner loop over a block vectorised by
 * the compiler (sin and cos as polynomials, which vectorise; no -ffast-math, so the sums keep
 * their order and the compensated summation survives).
 *
 * usage: c_probe BATCH STEPS THREADS REPEATS   -> prints one line of JSON
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#ifdef _OPENMP
#include <omp.h>
#endif

#define BLOCK 256
#define G 9.8f

/* sin and cos in float32 arithmetic, as jaxarm.trig.sincos: Cody-Waite reduction by pi/2 in three
 * parts and the Cephes polynomials on [-pi/4, pi/4]; branch-free, so the loop vectorises. */
static inline void sincos_poly(float x, float *s, float *c) {
    float j = rintf(x * 0.636619772367581343f);
    float r = ((x - j * 1.5703125f) - j * 4.837512969970703125e-4f) - j * 7.54978995489188216e-8f;
    float z = r * r;
    float sn = r + r * z * ((-1.9515295891e-4f * z + 8.3321608736e-3f) * z - 1.6666654611e-1f);
    float cs = 1.0f - 0.5f * z + z * z * ((2.443315711809948e-5f * z - 1.388731625493765e-3f) * z + 4.166664568298827e-2f);
    int q = (int)j & 3;
    float sa = (q & 1) ? cs : sn, ca = (q & 1) ? sn : cs;
    *s = (q & 2) ? -sa : sa;
    *c = ((q + 1) & 2) ? -ca : ca;
}

/* q'' of the book's arm (m1 = m2 = a1 = a2 = 1): M^-1 (tau - V - G) in closed form. */
static inline void accel(float q1, float q2, float d1, float d2, float t1, float t2, float *a1, float *a2) {
    float s1, c1, s2, c2;
    sincos_poly(q1, &s1, &c1);
    sincos_poly(q2, &s2, &c2);
    float c12 = c1 * c2 - s1 * s2;
    float m11 = 3.0f + 2.0f * c2, m12 = 1.0f + c2, m22 = 1.0f;
    float b1 = t1 + s2 * (2.0f * d1 * d2 + d2 * d2) - 2.0f * G * c1 - G * c12;
    float b2 = t2 - s2 * d1 * d1 - G * c12;
    float inv = 1.0f / (m11 * m22 - m12 * m12);
    *a1 = (m22 * b1 - m12 * b2) * inv;
    *a2 = (m11 * b2 - m12 * b1) * inv;
}

/* One block of BLOCK rollouts over all steps; its state stays in L1. */
static void block(int steps, float dt, const float *restrict kp, const float *restrict kv,
                  const float *restrict ref, float *restrict cost) {
    float q1[BLOCK], q2[BLOCK], d1[BLOCK], d2[BLOCK], acc[BLOCK], comp[BLOCK];
    for (int i = 0; i < BLOCK; i++) { q1[i] = 0.1f; q2[i] = 0.0f; d1[i] = 0.0f; d2[i] = 0.0f; acc[i] = 0.0f; comp[i] = 0.0f; }
    const float h = dt, h2 = dt / 2, h6 = dt / 6;
    for (int k = 0; k < steps; k++) {
        const float r1 = ref[4 * k], r2 = ref[4 * k + 1], rd1 = ref[4 * k + 2], rd2 = ref[4 * k + 3];
#pragma omp simd
        for (int i = 0; i < BLOCK; i++) {
            const float P = kp[i], V = kv[i];
            float x1 = q1[i], x2 = q2[i], v1 = d1[i], v2 = d2[i];
            float e1 = r1 - x1, e2 = r2 - x2;
            float t1 = V * (rd1 - v1) + P * e1, t2 = V * (rd2 - v2) + P * e2;
            float y = e1 * e1 + e2 * e2 - comp[i], s = acc[i] + y;  /* compensated sum, as jaxarm's */
            comp[i] = (s - acc[i]) - y;
            acc[i] = s;
            float ka1, ka2, kb1, kb2, kc1, kc2, kd1, kd2;
            accel(x1, x2, v1, v2, t1, t2, &ka1, &ka2);
            float u1 = v1 + h2 * ka1, u2 = v2 + h2 * ka2;
            accel(x1 + h2 * v1, x2 + h2 * v2, u1, u2, t1, t2, &kb1, &kb2);
            float w1 = v1 + h2 * kb1, w2 = v2 + h2 * kb2;
            accel(x1 + h2 * u1, x2 + h2 * u2, w1, w2, t1, t2, &kc1, &kc2);
            float z1 = v1 + h * kc1, z2 = v2 + h * kc2;
            accel(x1 + h * w1, x2 + h * w2, z1, z2, t1, t2, &kd1, &kd2);
            q1[i] = x1 + h6 * (v1 + 2 * u1 + 2 * w1 + z1);
            q2[i] = x2 + h6 * (v2 + 2 * u2 + 2 * w2 + z2);
            d1[i] = v1 + h6 * (ka1 + 2 * kb1 + 2 * kc1 + kd1);
            d2[i] = v2 + h6 * (ka2 + 2 * kb2 + 2 * kc2 + kd2);
        }
    }
    for (int i = 0; i < BLOCK; i++) cost[i] = acc[i] / steps;
}

/* The batch, padded to whole blocks, split over the threads. */
static void run(int blocks, int steps, float dt, const float *kp, const float *kv, const float *ref, float *cost) {
#pragma omp parallel for schedule(static)
    for (int b = 0; b < blocks; b++) block(steps, dt, kp + b * BLOCK, kv + b * BLOCK, ref, cost + b * BLOCK);
}

int main(int argc, char **argv) {
    if (argc != 5) { fprintf(stderr, "usage: %s BATCH STEPS THREADS REPEATS\n", argv[0]); return 2; }
    int batch = atoi(argv[1]), steps = atoi(argv[2]), threads = atoi(argv[3]), repeats = atoi(argv[4]);
    if (batch < 1 || steps < 1 || threads < 1 || repeats < 1) { fprintf(stderr, "all arguments must be >= 1\n"); return 2; }
#ifdef _OPENMP
    omp_set_num_threads(threads);
#else
    threads = 1;  /* built without OpenMP: one thread */
#endif
    const float dt = 1e-3f, w = (float)M_PI;
    int blocks = (batch + BLOCK - 1) / BLOCK, padded = blocks * BLOCK;
    float *kp = malloc(sizeof(float) * padded), *kv = malloc(sizeof(float) * padded), *cost = malloc(sizeof(float) * padded);
    float *ref = malloc(sizeof(float) * 4 * steps);
    for (int i = 0; i < padded; i++) {  /* kp log-spaced over [1e2, 10^3.4], kv = 2 sqrt(kp): the benchmark's gains */
        double e = batch > 1 ? 2.0 + 1.4 * (i < batch ? i : batch - 1) / (batch - 1) : 2.0;
        kp[i] = (float)pow(10.0, e); kv[i] = 2.0f * sqrtf(kp[i]);
    }
    for (int k = 0; k < steps; k++) {  /* the reference, once per step for the whole batch */
        double t = k * 1e-3;
        ref[4 * k] = (float)(0.1 * sin(w * t)); ref[4 * k + 1] = (float)(0.1 * cos(w * t));
        ref[4 * k + 2] = (float)(0.1 * w * cos(w * t)); ref[4 * k + 3] = (float)(-0.1 * w * sin(w * t));
    }
    run(blocks, steps, dt, kp, kv, ref, cost);  /* a first run, not timed */
    double *times = malloc(sizeof(double) * repeats);
    for (int r = 0; r < repeats; r++) {
        struct timespec a, b;
        clock_gettime(CLOCK_MONOTONIC, &a);
        run(blocks, steps, dt, kp, kv, ref, cost);
        clock_gettime(CLOCK_MONOTONIC, &b);
        times[r] = (b.tv_sec - a.tv_sec) + 1e-9 * (b.tv_nsec - a.tv_nsec);
    }
    printf("{\"threads\": %d, \"times_s\": [", threads);
    for (int r = 0; r < repeats; r++) printf("%s%.6f", r ? ", " : "", times[r]);
    printf("], \"costs_sample\": [");
    int n = batch < 64 ? batch : 64;
    for (int j = 0; j < n; j++) {
        int i = n > 1 ? (int)((double)j * (batch - 1) / (n - 1)) : 0;
        printf("%s%.9g", j ? ", " : "", cost[i]);
    }
    printf("]}\n");
    return 0;
}
