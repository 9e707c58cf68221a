/*
 * The Pendulum arm of plant_fmu/src/arm.c with a doStep that misbehaves on request
 * (tests/system/test_user_code.py): COSIM_TEST_FMU_MISCHIEF = "WHAT@STEP", WHAT one of
 * hang (a C loop that never returns), sleep (an hour), exit (exit(0)), segv, abort; STEP
 * the communication step (t / h, rounded) at which it starts. Unset, it is the arm.
 */
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#define model_do_step arm_do_step
#include "arm.c"
#undef model_do_step

int model_do_step(Model *m, double t, double h, char *msg);

static void mischief(double t, double h) {
    const char *spec = getenv("COSIM_TEST_FMU_MISCHIEF");
    char what[16];
    long at;
    if (spec == NULL || sscanf(spec, "%15[a-z]@%ld", what, &at) != 2) return;
    if (h <= 0.0 || (long)(t / h + 0.5) != at) return;
    if (strcmp(what, "hang") == 0) { volatile unsigned long n = 0; for (;;) n++; }
    if (strcmp(what, "sleep") == 0) sleep(3600);
    if (strcmp(what, "exit") == 0) exit(0);
    if (strcmp(what, "segv") == 0) raise(SIGSEGV);
    if (strcmp(what, "abort") == 0) abort();
}

int model_do_step(Model *m, double t, double h, char *msg) {
    mischief(t, h);
    return arm_do_step(m, t, h, msg);
}
