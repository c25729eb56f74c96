/* LD_PRELOAD shim for tests on kernels without SocketCAN: socket(PF_CAN) becomes an AF_UNIX
 * SOCK_SEQPACKET connection to $FAKECAN_SOCKET, where the test plays the bus (one 16-byte
 * struct can_frame per packet, so every read/write-size check in main.c still applies).
 * Each socket(PF_CAN) is a new connection, in order (the gateway's two interfaces are two; the
 * server tells them apart by the order it accepts them). if_nametoindex() knows only the names in
 * $FAKECAN_IFACE (comma-separated); any other name goes to libc (-> ENODEV), which exercises the
 * "no such device" path. CAN_RAW setsockopt and AF_CAN bind succeed as no-ops;
 * the filter set is written to $FAKECAN_FILTERS (one hex id per line) so a test can check it.
 * Test-only: never linked into actuator_controller. */
#include <dlfcn.h>
#include <errno.h>
#include <net/if.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <linux/can.h>
#include <linux/can/raw.h>

#define MAX_FAKE 8
static int fake_fds[MAX_FAKE];
static int n_fake;

static int is_fake(int fd) {
    for (int i = 0; i < n_fake; i++) {
        if (fake_fds[i] == fd) {
            return 1;
        }
    }
    return 0;
}

int socket(int domain, int type, int protocol) {
    static int (*real_socket)(int, int, int);
    if (real_socket == NULL) {
        *(void **)&real_socket = dlsym(RTLD_NEXT, "socket");
    }
    const char *path = getenv("FAKECAN_SOCKET");
    if (domain != PF_CAN || path == NULL) {
        return real_socket(domain, type, protocol);
    }
    int fd = real_socket(AF_UNIX, SOCK_SEQPACKET, 0);
    if (fd < 0) {
        return -1;
    }
    struct sockaddr_un a;
    memset(&a, 0, sizeof a);
    a.sun_family = AF_UNIX;
    strncpy(a.sun_path, path, sizeof a.sun_path - 1);
    if (connect(fd, (struct sockaddr *)&a, sizeof a) < 0) {
        int e = errno;
        close(fd);
        errno = e;
        return -1;
    }
    if (n_fake < MAX_FAKE) {
        fake_fds[n_fake++] = fd;
    }
    return fd;
}

unsigned int if_nametoindex(const char *name) {
    static unsigned (*real)(const char *);
    if (real == NULL) {
        *(void **)&real = dlsym(RTLD_NEXT, "if_nametoindex");
    }
    const char *fake = getenv("FAKECAN_IFACE");
    size_t n = strlen(name);
    for (unsigned idx = 42; fake && *fake; idx++) {
        const char *end = strchr(fake, ',');
        size_t len = end ? (size_t)(end - fake) : strlen(fake);
        if (len == n && strncmp(fake, name, n) == 0) {
            return idx;
        }
        fake = end ? end + 1 : fake + len;
    }
    return real(name);
}

int setsockopt(int fd, int level, int optname, const void *optval, socklen_t optlen) {
    static int (*real)(int, int, int, const void *, socklen_t);
    if (real == NULL) {
        *(void **)&real = dlsym(RTLD_NEXT, "setsockopt");
    }
    if (is_fake(fd) && level == SOL_CAN_RAW) {
        const char *out = getenv("FAKECAN_FILTERS");
        if (optname == CAN_RAW_FILTER && out) {
            FILE *f = fopen(out, "w");
            if (f) {
                const struct can_filter *flt = optval;
                for (size_t i = 0; i < optlen / sizeof *flt; i++) {
                    fprintf(f, "%x %x\n", flt[i].can_id, flt[i].can_mask);
                }
                fclose(f);
            }
        }
        return 0;
    }
    return real(fd, level, optname, optval, optlen);
}

int bind(int fd, const struct sockaddr *addr, socklen_t len) {
    static int (*real)(int, const struct sockaddr *, socklen_t);
    if (real == NULL) {
        *(void **)&real = dlsym(RTLD_NEXT, "bind");
    }
    if (is_fake(fd) && addr->sa_family == AF_CAN) {
        return 0;
    }
    return real(fd, addr, len);
}

/* $FAKECAN_FAIL_AFTER=N: every write to the fake socket after the N-th fails with
 * $FAKECAN_FAIL_ERRNO (ENOBUFS: a TX queue that stays full, or ENETDOWN: the interface went
 * down), for the controller's bus-error reaction (tests/unit/test_controller_busdown.py). */
ssize_t write(int fd, const void *buf, size_t n) {
    static ssize_t (*real)(int, const void *, size_t);
    static long writes;
    if (real == NULL) {
        *(void **)&real = dlsym(RTLD_NEXT, "write");
    }
    const char *after = getenv("FAKECAN_FAIL_AFTER");
    if (is_fake(fd) && after && ++writes > atol(after)) {
        const char *e = getenv("FAKECAN_FAIL_ERRNO");
        errno = e && strcmp(e, "ENETDOWN") == 0 ? ENETDOWN : ENOBUFS;
        return -1;
    }
    return real(fd, buf, n);
}
