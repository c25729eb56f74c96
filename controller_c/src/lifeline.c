/* lifeline: die with the harness (lifeline.h). */
#include "lifeline.h"

#include <errno.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <unistd.h>

int lifeline_from_env(const char *prog) {
    const char *v = getenv(LIFELINE_ENV);
    if (v == NULL || *v == '\0') {
        return 0;
    }
    char *end = NULL;
    errno = 0;
    long pid = strtol(v, &end, 10);
    if (errno != 0 || end == v || *end != '\0' || pid < 1) {
        fprintf(stderr, "%s: %s=%s: a process ID expected\n", prog, LIFELINE_ENV, v);
        return 2;
    }
    if (prctl(PR_SET_PDEATHSIG, SIGTERM) != 0) {
        fprintf(stderr, "%s: prctl(PR_SET_PDEATHSIG): %s\n", prog, strerror(errno));
        return 1;
    }
    if ((long)getppid() != pid) { /* the parent died before the prctl: nobody will signal us */
        fprintf(stderr, "%s: parent process %ld (%s) is gone; exiting\n", prog, pid, LIFELINE_ENV);
        return 1;
    }
    unsetenv(LIFELINE_ENV);
    return 0;
}
