/*
 * railnav_c_consume: live C consumer of a railnav channel.
 *
 *   cargo build --example railnav_c_sub
 *   cc -std=c11 -O2 -I include -I tools/consumers/c tools/consumers/c/railnav_c_consume.c \
 *      -L target/debug/examples -lrailnav_c_sub -Wl,-rpath,$PWD/target/debug/examples \
 *      -o railnav_c_consume
 *   ./railnav_c_consume pipelines/demo.toml imu [COUNT]
 *
 * Prints one CSV line per message: seq,t_s,<kind-specific fields>; ends on
 * END_OF_STREAM, after COUNT messages, or on SIGINT. Reports the messages
 * lost to overflow (sequence gaps) on stderr.
 */
#define _POSIX_C_SOURCE 199309L
#include <inttypes.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "railnav_channels.h"
#include "railnav_sub.h"

static volatile sig_atomic_t stop;
static void on_signal(int s) { (void)s; stop = 1; }

int main(int argc, char **argv) {
    if (argc < 3 || argc > 4) {
        fprintf(stderr, "usage: %s PIPELINE.toml CHANNEL [COUNT]\n", argv[0]);
        return 1;
    }
    unsigned long long want = argc == 4 ? strtoull(argv[3], NULL, 10) : 0;
    char err[512];
    railnav_sub_t *s = railnav_sub_open(argv[1], argv[2], 0, err, sizeof err);
    if (!s) {
        fprintf(stderr, "railnav_c_consume: %s\n", err);
        return 2;
    }
    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);
    uint16_t kind = railnav_sub_kind(s);
    size_t size = railnav_sub_msg_size(s);
    /* Aligned storage large enough for any message. */
    static union {
        railnav_header_t h;
        railnav_imu_sample_t imu;
        railnav_nav_state_t nav;
        railnav_gnss_fix_t gnss;
        railnav_filter_epoch_t fe;
        railnav_smoothed_state_t sm;
        railnav_health_t health;
        unsigned char bytes[sizeof(railnav_filter_epoch_t)];
    } m;
    unsigned long long received = 0, lost = 0;
    uint64_t last_seq = 0;
    int have_seq = 0, eos = 0;
    struct timespec tick = {0, 10 * 1000 * 1000};
    fprintf(stderr, "railnav_c_consume: subscribed to %s (kind %u, %zu bytes)\n", argv[2], kind,
            size);
    while (!stop && !eos && !(want && received >= want)) {
        int r;
        while ((r = railnav_sub_receive(s, &m, sizeof m)) == 1) {
            if (m.h.layout != RAILNAV_LAYOUT_VERSION || m.h.kind != kind) {
                fprintf(stderr, "railnav_c_consume: layout %u kind %u, expected %u / %u\n",
                        m.h.layout, m.h.kind, RAILNAV_LAYOUT_VERSION, kind);
                railnav_sub_close(s);
                return 2;
            }
            if (m.h.flags & RAILNAV_FLAG_END_OF_STREAM) {
                eos = 1; /* carries no data */
                break;
            }
            if (have_seq && m.h.seq > last_seq + 1) lost += m.h.seq - last_seq - 1;
            last_seq = m.h.seq;
            have_seq = 1;
            received++;
            printf("%" PRIu64 ",%.17g", m.h.seq, m.h.t_s);
            switch (kind) {
            case RAILNAV_KIND_IMU:
                printf(",%.17g,%.17g,%.17g,%.17g,%.17g,%.17g", m.imu.dtheta_rad[0],
                       m.imu.dtheta_rad[1], m.imu.dtheta_rad[2], m.imu.dvel_mps[0],
                       m.imu.dvel_mps[1], m.imu.dvel_mps[2]);
                break;
            case RAILNAV_KIND_NAV:
                printf(",%.17g,%.17g,%.17g", m.nav.lat_rad, m.nav.lon_rad, m.nav.h_m);
                break;
            case RAILNAV_KIND_SMOOTHED:
                printf(",%.17g,%.17g,%.17g", m.sm.nav.lat_rad, m.sm.nav.lon_rad, m.sm.nav.h_m);
                break;
            case RAILNAV_KIND_GNSS:
                printf(",%.17g,%.17g,%.17g", m.gnss.lat_rad, m.gnss.lon_rad, m.gnss.h_m);
                break;
            case RAILNAV_KIND_HEALTH: {
                char st[33];
                memcpy(st, m.health.stage, 32);
                st[32] = 0;
                printf(",%s,%u", st, m.health.state);
                break;
            }
            default: break;
            }
            printf("\n");
            if (want && received >= want) break;
        }
        if (r < 0) {
            fprintf(stderr, "railnav_c_consume: %s\n", railnav_sub_last_error(s));
            railnav_sub_close(s);
            return 2;
        }
        if (!eos && !(want && received >= want)) nanosleep(&tick, NULL);
    }
    fflush(stdout);
    fprintf(stderr,
            "railnav_c_consume: %llu messages, %llu lost to overflow (sequence gaps), "
            "end_of_stream=%s\n",
            received, lost, eos ? "yes" : "no");
    railnav_sub_close(s);
    return 0;
}
