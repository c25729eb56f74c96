/* rt: what Linux offers a process for real time, for actuator_controller and tools/rig_host
 * (docs/realtime.md): SCHED_FIFO at a priority, mlockall(MCL_CURRENT | MCL_FUTURE), CPU
 * affinity. The same steps rt-tests' cyclictest takes before its measuring loop.
 *
 * One option, --rt SPEC, with SPEC a comma-separated list of
 *   fifo=N    SCHED_FIFO at priority N (1..99)
 *   mlock     lock all current and future pages in memory
 *   cpu=N     run on CPU N only
 *   demand    every item is demanded (as if each had a trailing '!')
 * An item with a trailing '!' (fifo=80!, mlock!, cpu=1!) is demanded: if it cannot be had the
 * program exits 2. Otherwise it is requested: what cannot be had is said once, on one line, and
 * the program goes on without it. */
#ifndef RT_H
#define RT_H

#include <stddef.h>
#include <stdio.h>

#define RT_PRIO_MIN 1
#define RT_PRIO_MAX 99
#define RT_CPU_MAX 1023 /* CPU_SETSIZE - 1 */

typedef struct {
    int fifo;   /* SCHED_FIFO priority, 0 = not asked */
    int mlock;  /* 1 = asked */
    int cpu;    /* -1 = not asked */
    int demand; /* bit per item: RT_FIFO, RT_MLOCK, RT_CPU */
} rt_options_t;

enum { RT_FIFO = 1, RT_MLOCK = 2, RT_CPU = 4 };

#define RT_OPTIONS_NONE ((rt_options_t){.fifo = 0, .mlock = 0, .cpu = -1, .demand = 0})

/* What was had after rt_apply (for the statistics JSON). */
typedef struct {
    rt_options_t asked;
    int fifo, mlock, cpu; /* had: priority (0 = none), 1/0, CPU (-1 = not pinned) */
    char missing[512];    /* what could not be had, "" if nothing */
} rt_state_t;

/* Parse SPEC into *o. Returns 0, or -1 with a message naming the bad item in err. */
int rt_parse(const char *spec, rt_options_t *o, char *err, size_t errlen);

/* Apply *o to the calling process. Returns 0 (requested items that failed are printed once on
 * stderr as "PROG: real time: could not get ...; going on without"), or 2 when a demanded item
 * could not be had (message printed). */
int rt_apply(const char *prog, const rt_options_t *o, rt_state_t *st);

/* "rt":{...} (no leading or trailing comma). */
void rt_json(FILE *f, const rt_state_t *st);

#endif
