/* Whether the machine's two vCPUs are two physical cores or two hardware threads of one core,
 * on a VM without hardware counters. Eight independent chains of AVX2 multiplies keep the core's
 * two floating-point multiply ports busy (throughput-bound, not latency-bound). Two hardware
 * threads of one core share those ports, so two copies at once would each run at about half the
 * rate of one alone; two physical cores run both at the full rate. The dependent-add probe of
 * clock_ghz.c cannot tell these apart (one add per cycle leaves a core's ports mostly idle).
 * Build and run: gcc -O2 -mavx2 -o /tmp/port_probe tools/port_probe.c && /tmp/port_probe
 * and two at once: (/tmp/port_probe & /tmp/port_probe; wait)
 */
#include <stdio.h>
#include <time.h>

int main(void) {
    struct timespec a, b;
    const double k = 0.9999999;
    const long n = 400000000L;
    clock_gettime(CLOCK_MONOTONIC, &a);
    /* ymm0-7: the chains, ymm8: the factor; written in assembly so that the chains stay in
     * registers (the compiler spilled them to memory otherwise) */
    __asm__ volatile(
        "vbroadcastsd %1, %%ymm8\n"
        "vmovapd %%ymm8, %%ymm0\n vmovapd %%ymm8, %%ymm1\n vmovapd %%ymm8, %%ymm2\n"
        "vmovapd %%ymm8, %%ymm3\n vmovapd %%ymm8, %%ymm4\n vmovapd %%ymm8, %%ymm5\n"
        "vmovapd %%ymm8, %%ymm6\n vmovapd %%ymm8, %%ymm7\n"
        "mov %0, %%rcx\n"
        "1:\n"
        "vmulpd %%ymm8, %%ymm0, %%ymm0\n vmulpd %%ymm8, %%ymm1, %%ymm1\n"
        "vmulpd %%ymm8, %%ymm2, %%ymm2\n vmulpd %%ymm8, %%ymm3, %%ymm3\n"
        "vmulpd %%ymm8, %%ymm4, %%ymm4\n vmulpd %%ymm8, %%ymm5, %%ymm5\n"
        "vmulpd %%ymm8, %%ymm6, %%ymm6\n vmulpd %%ymm8, %%ymm7, %%ymm7\n"
        "dec %%rcx\n jnz 1b\n"
        "vzeroupper\n"
        :
        : "r"(n), "m"(k)
        : "rcx", "xmm0", "xmm1", "xmm2", "xmm3", "xmm4", "xmm5", "xmm6", "xmm7", "xmm8", "cc");
    clock_gettime(CLOCK_MONOTONIC, &b);
    double t = (b.tv_sec - a.tv_sec) + 1e-9 * (b.tv_nsec - a.tv_nsec);
    printf("%.3f s for %ld vector multiplies: %.2f G per second\n", t, 8 * n, 8 * n / t / 1e9);
    return 0;
}
