/* Cost of a clock read and of a datagram round trip, for bench/bench_guest_clock.py. */
#include <stdio.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

static long long now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1000000000LL + t.tv_nsec;
}

int main(void) {
    long long t0 = now_ns();
    long n = 0;
    while (now_ns() - t0 < 200000000LL) { /* 0.2 s of back-to-back reads */
        n++;
    }
    printf("clock_gettime_ns %.1f\n", 2e8 / (double)n);
    int sv[2];
    if (socketpair(AF_UNIX, SOCK_DGRAM, 0, sv) != 0) {
        perror("socketpair");
        return 1;
    }
    char b[16] = {0};
    const int rounds = 20000;
    t0 = now_ns();
    for (int i = 0; i < rounds; i++) {
        if (send(sv[0], b, sizeof b, 0) != (ssize_t)sizeof b ||
            recv(sv[1], b, sizeof b, 0) != (ssize_t)sizeof b) {
            perror("send/recv");
            return 1;
        }
    }
    printf("send_recv_ns %.1f\n", (double)(now_ns() - t0) / rounds);
    return 0;
}
