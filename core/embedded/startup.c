/* Start-up of the adaptid test and footprint programs on an Arm Cortex-M4F (QEMU's mps2-an386).
 *
 * The vector table's first two words are the initial stack pointer and the reset handler. The reset
 * handler copies .data from flash, zeroes .bss, turns the FPU on (CPACR, coprocessors 10 and 11),
 * and calls main with the command line that the host passed through semihosting. main's return
 * value becomes the emulator's exit status (SYS_EXIT_EXTENDED), so ctest sees it, 77 (skipped)
 * included. A fault ends the run with status 3.
 *
 * Output and files go through newlib's semihosting library (rdimon) in the test programs; the
 * footprint programs link no C library I/O at all (ADAPTID_NO_STDIO). */
#include <stdint.h>
#include <string.h>
#ifndef ADAPTID_NO_STDIO
#include <stdio.h>
extern void initialise_monitor_handles(void);
#endif

extern int main(int argc, char **argv);
extern uint32_t __stack_top, __data_load, __data_start, __data_end, __bss_start__, __bss_end__;

#define SYS_GET_CMDLINE 0x15
#define SYS_EXIT_EXTENDED 0x20
#define ADP_STOPPED_APPLICATION_EXIT 0x20026

static int semihost(int op, void *arg) {
    register int r0 __asm__("r0") = op;
    register void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

__attribute__((noreturn)) void adaptid_target_exit(int status) {
    uint32_t block[2];
    block[0] = ADP_STOPPED_APPLICATION_EXIT;
    block[1] = (uint32_t)status;
    for (;;) semihost(SYS_EXIT_EXTENDED, block);
}

#define MAX_ARGS 8
static char cmdline[1024];
static char *argv_[MAX_ARGS + 1];

static int command_line(void) {
    uint32_t block[2];
    int argc = 0;
    char *s = cmdline;
    block[0] = (uint32_t)(uintptr_t)cmdline;
    block[1] = sizeof cmdline - 1;
    if (semihost(SYS_GET_CMDLINE, block) != 0) return 0;
    cmdline[block[1] < sizeof cmdline ? block[1] : sizeof cmdline - 1] = '\0';
    while (*s && argc < MAX_ARGS) {
        while (*s == ' ') *s++ = '\0';
        if (!*s) break;
        argv_[argc++] = s;
        while (*s && *s != ' ') ++s;
    }
    argv_[argc] = 0;
    return argc;
}

__attribute__((noreturn)) void Reset_Handler(void) {
    volatile uint32_t *cpacr = (volatile uint32_t *)0xE000ED88u;
    int argc, status;
    memcpy(&__data_start, &__data_load, (size_t)((char *)&__data_end - (char *)&__data_start));
    memset(&__bss_start__, 0, (size_t)((char *)&__bss_end__ - (char *)&__bss_start__));
    *cpacr |= 0xFu << 20;
    __asm__ volatile("dsb\n\tisb" ::: "memory");
#ifndef ADAPTID_NO_STDIO
    initialise_monitor_handles();
#endif
    argc = command_line();
    status = main(argc, argv_);
#ifndef ADAPTID_NO_STDIO
    fflush(0);
#endif
    adaptid_target_exit(status);
}

static void Fault_Handler(void) { adaptid_target_exit(3); }

__attribute__((section(".vectors"), used)) static void (*const vectors[16])(void) = {
    (void (*)(void))(uintptr_t)&__stack_top, Reset_Handler, Fault_Handler, Fault_Handler, Fault_Handler,
    Fault_Handler, Fault_Handler, 0, 0, 0, 0, Fault_Handler, Fault_Handler, 0, Fault_Handler, Fault_Handler,
};
