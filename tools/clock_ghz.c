/* The core's clock while it runs, for instructions-per-cycle figures on a machine without
 * hardware counters (a VM): 2e9 dependent integer adds take one cycle each, so their time gives
 * the cycles per second. Build and run: gcc -O1 -o /tmp/clock_ghz tools/clock_ghz.c && /tmp/clock_ghz
 */
#include <stdio.h>
#include <time.h>

int main(void) {
    struct timespec a, b;
    unsigned long x = 1;
    const long n = 2000000000L;
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (long i = 0; i < n; i++) {
        __asm__ volatile("add $1, %0" : "+r"(x));
    }
    clock_gettime(CLOCK_MONOTONIC, &b);
    double t = (b.tv_sec - a.tv_sec) + 1e-9 * (b.tv_nsec - a.tv_nsec);
    printf("%.3f s for %ld dependent adds: %.2f GHz at one add per cycle\n", t, n, n / t / 1e9);
    return 0;
}
