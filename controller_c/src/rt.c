/* rt: SCHED_FIFO, mlockall and CPU affinity as options (rt.h, docs/realtime.md). */
#include "rt.h"

#include <errno.h>
#include <sched.h>
#include <stdint.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/resource.h>
#include <unistd.h>

#include "numparse.h"

/* One item of SPEC, [s, s + n). Returns 0 or -1 (err set). */
static int parse_item(const char *s, size_t n, rt_options_t *o, char *err, size_t errlen) {
    char item[64];
    if (n == 0 || n >= sizeof item) {
        snprintf(err, errlen, "--rt: empty or overlong item in the list");
        return -1;
    }
    memcpy(item, s, n);
    item[n] = '\0';
    int bang = item[n - 1] == '!';
    if (bang) {
        item[n - 1] = '\0';
    }
    uint64_t v;
    if (strcmp(item, "demand") == 0 && !bang) {
        o->demand = RT_FIFO | RT_MLOCK | RT_CPU;
    } else if (strcmp(item, "mlock") == 0) {
        o->mlock = 1;
        o->demand |= bang ? RT_MLOCK : 0;
    } else if (strncmp(item, "fifo=", 5) == 0) {
        if (parse_uint(item + 5, RT_PRIO_MIN, RT_PRIO_MAX, &v) != 0) {
            snprintf(err, errlen,
                     "--rt: fifo: SCHED_FIFO priority must be an integer %d..%d, got '%s'",
                     RT_PRIO_MIN, RT_PRIO_MAX, item + 5);
            return -1;
        }
        o->fifo = (int)v;
        o->demand |= bang ? RT_FIFO : 0;
    } else if (strncmp(item, "cpu=", 4) == 0) {
        if (parse_uint(item + 4, 0, RT_CPU_MAX, &v) != 0) {
            snprintf(err, errlen, "--rt: cpu: a CPU number 0..%d expected, got '%s'", RT_CPU_MAX,
                     item + 4);
            return -1;
        }
        o->cpu = (int)v;
        o->demand |= bang ? RT_CPU : 0;
    } else {
        snprintf(err, errlen,
                 "--rt: unknown item '%s' (expected fifo=N, mlock, cpu=N, each with an optional "
                 "'!', or demand)",
                 item);
        return -1;
    }
    return 0;
}

int rt_parse(const char *spec, rt_options_t *o, char *err, size_t errlen) {
    *o = RT_OPTIONS_NONE;
    if (strcmp(spec, "off") == 0) {
        return 0;
    }
    const char *s = spec;
    for (;;) {
        const char *comma = strchr(s, ',');
        size_t n = comma ? (size_t)(comma - s) : strlen(s);
        if (parse_item(s, n, o, err, errlen) != 0) {
            return -1;
        }
        if (!comma) {
            return 0;
        }
        s = comma + 1;
    }
}

/* Append "what (why)" to the missing list of st. */
static void note(rt_state_t *st, const char *what, const char *why) {
    size_t off = strlen(st->missing);
    snprintf(st->missing + off, sizeof st->missing - off, "%s%s (%s)", off ? "; " : "", what, why);
}

/* The CPUs this process may run on, as "0-1" or "0,2,3", into buf. */
static void allowed_cpus(char *buf, size_t len) {
    cpu_set_t set;
    buf[0] = '\0';
    if (sched_getaffinity(0, sizeof set, &set) != 0) {
        snprintf(buf, len, "unknown");
        return;
    }
    size_t off = 0;
    for (int c = 0; c < CPU_SETSIZE && off < len; c++) {
        if (!CPU_ISSET(c, &set)) {
            continue;
        }
        int e = c;
        while (e + 1 < CPU_SETSIZE && CPU_ISSET(e + 1, &set)) {
            e++;
        }
        off += (size_t)snprintf(buf + off, len - off, e > c ? "%s%d-%d" : "%s%d", off ? "," : "", c,
                                e);
        c = e;
    }
}

static void apply_cpu(const rt_options_t *o, rt_state_t *st) {
    cpu_set_t set;
    CPU_ZERO(&set);
    CPU_SET(o->cpu, &set);
    char what[32], why[160], cpus[96];
    snprintf(what, sizeof what, "CPU affinity %d", o->cpu);
    if (sched_setaffinity(0, sizeof set, &set) == 0) {
        st->cpu = o->cpu;
        return;
    }
    int e = errno;
    allowed_cpus(cpus, sizeof cpus);
    if (e == EINVAL) {
        snprintf(why, sizeof why, "CPU %d does not exist or is not available; available: %s",
                 o->cpu, cpus);
    } else {
        snprintf(why, sizeof why, "%s", strerror(e));
    }
    note(st, what, why);
}

static void apply_mlock(rt_state_t *st) {
    if (mlockall(MCL_CURRENT | MCL_FUTURE) == 0) {
        st->mlock = 1;
        return;
    }
    int e = errno;
    char why[160];
    struct rlimit rl;
    if ((e == ENOMEM || e == EPERM) && getrlimit(RLIMIT_MEMLOCK, &rl) == 0) {
        snprintf(why, sizeof why,
                 "%s: needs root, CAP_IPC_LOCK or a larger RLIMIT_MEMLOCK (%lld kB)", strerror(e),
                 rl.rlim_cur == RLIM_INFINITY ? -1LL : (long long)(rl.rlim_cur / 1024));
    } else {
        snprintf(why, sizeof why, "%s", strerror(e));
    }
    note(st, "mlockall", why);
}

static void apply_fifo(const rt_options_t *o, rt_state_t *st) {
    struct sched_param sp = {.sched_priority = o->fifo};
    if (sched_setscheduler(0, SCHED_FIFO, &sp) == 0) {
        st->fifo = o->fifo;
        return;
    }
    int e = errno;
    char what[32], why[200];
    snprintf(what, sizeof what, "SCHED_FIFO %d", o->fifo);
    struct rlimit rl;
    if (e == EPERM && getrlimit(RLIMIT_RTPRIO, &rl) == 0) {
        snprintf(why, sizeof why,
                 "%s: needs root, CAP_SYS_NICE or RLIMIT_RTPRIO >= %d (it is %lld)", strerror(e),
                 o->fifo, rl.rlim_cur == RLIM_INFINITY ? -1LL : (long long)rl.rlim_cur);
    } else {
        snprintf(why, sizeof why, "%s", strerror(e));
    }
    note(st, what, why);
}

/* Touch a stack's worth of pages once, so the loop takes no page fault on it (cyclictest does
 * the same after mlockall). */
static void prefault_stack(void) {
    volatile unsigned char buf[64 * 1024];
    memset((void *)buf, 0, sizeof buf);
}

int rt_apply(const char *prog, const rt_options_t *o, rt_state_t *st) {
    memset(st, 0, sizeof *st);
    st->asked = *o;
    st->cpu = -1;
    int failed = 0;
    struct {
        int asked, bit;
    } items[] = {{o->cpu >= 0, RT_CPU}, {o->mlock, RT_MLOCK}, {o->fifo > 0, RT_FIFO}};
    for (size_t i = 0; i < sizeof items / sizeof items[0]; i++) {
        if (!items[i].asked) {
            continue;
        }
        size_t before = strlen(st->missing);
        if (items[i].bit == RT_CPU) {
            apply_cpu(o, st);
        } else if (items[i].bit == RT_MLOCK) {
            apply_mlock(st);
        } else {
            apply_fifo(o, st);
        }
        if (strlen(st->missing) != before && (o->demand & items[i].bit)) {
            failed = 1;
        }
    }
    if (st->mlock) {
        prefault_stack();
    }
    if (failed) {
        fprintf(stderr, "%s: real time: demanded but could not get: %s\n", prog, st->missing);
        return 2;
    }
    if (st->missing[0]) {
        fprintf(stderr, "%s: real time: could not get %s; going on without\n", prog, st->missing);
    }
    return 0;
}

static void json_str(FILE *f, const char *s) {
    fputc('"', f);
    for (; *s; s++) {
        if (*s == '"' || *s == '\\') {
            fputc('\\', f);
        }
        fputc((unsigned char)*s < 0x20 ? ' ' : *s, f);
    }
    fputc('"', f);
}

void rt_json(FILE *f, const rt_state_t *st) {
    fprintf(f, "\"rt\":{\"asked\":{\"fifo\":%d,\"mlock\":%s,\"cpu\":%d},", st->asked.fifo,
            st->asked.mlock ? "true" : "false", st->asked.cpu);
    fprintf(f, "\"fifo\":%d,\"mlock\":%s,\"cpu\":%d,\"missing\":", st->fifo,
            st->mlock ? "true" : "false", st->cpu);
    json_str(f, st->missing);
    fputc('}', f);
}
