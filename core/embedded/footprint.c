/* Footprint of a generated observer on the Cortex-M4F (benchmarks/embedded.py): paints the stack,
 * runs adaptid_model_init, K samples (argv[1], default 100) from samples.h and a read of x^ and the
 * estimates, and writes through
 * semihosting "workspace=<bytes> stack=<bytes> refused=<count>": the workspace adaptid asks for and
 * the deepest stack that init, reset and step reached below main's frame. Instructions per sample
 * come from two runs of different K under QEMU's instruction trace. */
#include "adaptid_model.h"
#include "samples.h"

#include <stdint.h>

#define PAINT 0x5AA5C33Cu
#define PAINT_BYTES 6144u /* below main's frame, far more than the observer uses */

static void put(const char *s) {
    register int r0 __asm__("r0") = 0x04; /* SYS_WRITE0 */
    register const char *r1 __asm__("r1") = s;
    __asm__ volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
}

static char *number(char *p, unsigned long v) {
    char tmp[12];
    int k = 0;
    do tmp[k++] = (char)('0' + v % 10); while ((v /= 10) != 0);
    while (k) *p++ = tmp[--k];
    return p;
}

__attribute__((noinline)) static void paint(uint32_t *top) {
    volatile uint32_t *w = top - PAINT_BYTES / 4;
    while (w < top - 64) *w++ = PAINT; /* leaves this function's own frame alone */
}

int main(int argc, char **argv) {
    uint32_t here, *top, *w;
    unsigned long K = 100, k, refused = 0;
    const double h = adaptid_model_samples_t[1] - adaptid_model_samples_t[0];
    double t;
    char out[96], *p = out;
    const char *s;
    if (argc > 1)
        for (K = 0, s = argv[1]; *s >= '0' && *s <= '9'; ++s) K = 10 * K + (unsigned long)(*s - '0');
    top = (uint32_t *)((uintptr_t)&here & ~(uintptr_t)7);
    paint(top);
    if (adaptid_model_init() != ADAPTID_OK) return 255;
    for (k = 0, t = 0; k < K; ++k, t += h) {
        const unsigned long j = k % ADAPTID_MODEL_SAMPLES;
        refused += adaptid_model_step(t, adaptid_model_samples_y + j * ADAPTID_MODEL_P,
                                      adaptid_model_samples_u + j * ADAPTID_MODEL_INPUTS, 0) != ADAPTID_OK;
    }
    {
        adaptid_real x[ADAPTID_MODEL_N], th[ADAPTID_MODEL_Q]; /* what a firmware reads: x^ and the estimates */
        adaptid_model_x_hat(x);
        adaptid_model_estimates(th);
        refused += !(x[0] == x[0]) + !(th[0] == th[0]); /* used, and NaN would count */
    }
    for (w = top - PAINT_BYTES / 4; w < top && *w == PAINT; ++w) {
    }
    for (s = "workspace="; *s; ++s) *p++ = *s;
    p = number(p, (unsigned long)adaptid_model_workspace_bytes());
    for (s = " stack="; *s; ++s) *p++ = *s;
    p = number(p, (unsigned long)((uintptr_t)top - (uintptr_t)w));
    for (s = " refused="; *s; ++s) *p++ = *s;
    p = number(p, refused);
    *p++ = '\n';
    *p = 0;
    put(out);
    return 0;
}
