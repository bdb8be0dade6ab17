// The CPU's vector multiply-add rate, the ceiling of a software Vulkan
// driver's f32 kernels (docs/performance.md, 2026-12-21): 8-wide f32 on
// every core, as separate multiplies and adds (what llvmpipe emits for
// WGSL's fma(): NIR's lower_ffma32) and as fused multiply-adds.
//
//   gcc -O2 -mavx2 -mfma -ffp-contract=off -o cpu-peak scripts/cpu-peak.c -lpthread
//   ./cpu-peak "$(nproc)"
//
// Each thread keeps 8 independent accumulators (as the matching kernel's
// 4 x 2 tile does), each fed a product of two registers; the empty asm
// keeps the compiler from hoisting the products out of the loop.
#include <immintrin.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#define ITERATIONS 100000000L
#define CHAINS 8

// One thread's loop, `STEP` the instruction under test; each variant is
// its own function, so that its accumulators stay in registers.
#define SPIN(name, STEP)                                                \
    static void *name(void *out) {                                      \
        __m256 acc[CHAINS], y[CHAINS];                                  \
        for (int i = 0; i < CHAINS; i++) {                              \
            acc[i] = _mm256_set1_ps(i * 1e-3f);                         \
            y[i] = _mm256_set1_ps(1e-6f * (i + 1));                     \
        }                                                               \
        __m256 x = _mm256_set1_ps(0.9999f);                             \
        for (long k = 0; k < ITERATIONS; k++) {                         \
            _Pragma("GCC unroll 8")                                     \
            for (int i = 0; i < CHAINS; i++) acc[i] = STEP;             \
            __asm__ volatile("" : "+x"(x));                             \
        }                                                               \
        float sum = 0, lane[8];                                         \
        for (int i = 0; i < CHAINS; i++) {                              \
            _mm256_storeu_ps(lane, acc[i]);                             \
            sum += lane[0];                                             \
        }                                                               \
        *(float *)out = sum;                                            \
        return 0;                                                       \
    }

SPIN(spin_separate, _mm256_add_ps(_mm256_mul_ps(x, y[i]), acc[i]))
SPIN(spin_fused, _mm256_fmadd_ps(x, y[i], acc[i]))

static double rate(int threads, void *(*spin)(void *)) {
    pthread_t t[256];
    float out[256];
    struct timespec a, b;
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (int i = 0; i < threads; i++) pthread_create(&t[i], 0, spin, &out[i]);
    for (int i = 0; i < threads; i++) pthread_join(t[i], 0);
    clock_gettime(CLOCK_MONOTONIC, &b);
    double s = (b.tv_sec - a.tv_sec) + (b.tv_nsec - a.tv_nsec) * 1e-9;
    return threads * (double)ITERATIONS * CHAINS * 8 / s / 1e9;
}

int main(int argc, char **argv) {
    int threads = argc > 1 ? atoi(argv[1]) : 1;
    if (threads < 1 || threads > 256) {
        fprintf(stderr, "threads must be 1..256, not %s\n", argv[1]);
        return 1;
    }
    double separate = rate(threads, spin_separate);
    double fma = rate(threads, spin_fused);
    printf("%d threads: multiply + add %.1f G lane-MAC/s, fused %.1f G lane-MAC/s (8-wide f32)\n", threads, separate, fma);
    return 0;
}
