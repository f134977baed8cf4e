/* Read bandwidth of one core, from a buffer of SIZE_MB (a whole number, default 4: in the
 * shared L3; 512: in main memory), for the two-thread question of README "Speed": run one copy alone, then two at
 * once; if the two together get much less than twice one, the cores share the limit.
 * Build and run: gcc -O2 -mavx2 -o /tmp/stream_probe tools/stream_probe.c && /tmp/stream_probe 4
 */
#include <immintrin.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

int main(int argc, char **argv) {
    long mb = argc > 1 ? atol(argv[1]) : 4;
    if (mb < 1) {
        fprintf(stderr, "usage: stream_probe [SIZE_MB], a whole number of at least 1\n");
        return 2;
    }
    long n = mb * 1024 * 1024 / 8;
    double *x = aligned_alloc(64, n * 8);
    if (!x) {
        fprintf(stderr, "stream_probe: cannot allocate %ld MB\n", mb);
        return 1;
    }
    for (long i = 0; i < n; i++) x[i] = 1.0;
    long passes = (16L << 30) / (n * 8); /* about 16 GiB read in all */
    if (passes < 1) passes = 1;
    struct timespec a, b;
    /* eight independent sums, so that the adds' latency does not bound the loads */
    __m256d s0 = _mm256_setzero_pd(), s1 = s0, s2 = s0, s3 = s0, s4 = s0, s5 = s0, s6 = s0,
            s7 = s0;
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (long p = 0; p < passes; p++) {
        for (long i = 0; i < n; i += 32) {
            s0 = _mm256_add_pd(s0, _mm256_load_pd(x + i));
            s1 = _mm256_add_pd(s1, _mm256_load_pd(x + i + 4));
            s2 = _mm256_add_pd(s2, _mm256_load_pd(x + i + 8));
            s3 = _mm256_add_pd(s3, _mm256_load_pd(x + i + 12));
            s4 = _mm256_add_pd(s4, _mm256_load_pd(x + i + 16));
            s5 = _mm256_add_pd(s5, _mm256_load_pd(x + i + 20));
            s6 = _mm256_add_pd(s6, _mm256_load_pd(x + i + 24));
            s7 = _mm256_add_pd(s7, _mm256_load_pd(x + i + 28));
        }
    }
    clock_gettime(CLOCK_MONOTONIC, &b);
    double t = (b.tv_sec - a.tv_sec) + 1e-9 * (b.tv_nsec - a.tv_nsec);
    __m256d s = _mm256_add_pd(_mm256_add_pd(_mm256_add_pd(s0, s1), _mm256_add_pd(s2, s3)),
                              _mm256_add_pd(_mm256_add_pd(s4, s5), _mm256_add_pd(s6, s7)));
    double sum = s[0] + s[1] + s[2] + s[3];
    printf("%ld MB buffer: %.1f GB/s read (%.3f s; checksum %.0f)\n", mb,
           passes * n * 8 / t / 1e9, t, sum);
    return 0;
}
