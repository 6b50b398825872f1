/*
 * railnav_sub.h -- live subscription to a railnav channel from C.
 *
 * Implemented by librailnav_c_sub.so (tools/consumers/c/railnav_c_sub.rs,
 * `cargo build --example railnav_c_sub`), a thin C ABI over railnav's own
 * iceoryx2 0.10 service helper: the service name and every setting come from
 * the pipeline file, exactly as the pipeline's stages open them.
 *
 * The subscription is the channel's consumer tap (railnav/<P>/<channel>/tap,
 * safe overflow): a slow C consumer loses its own oldest samples and never
 * slows the pipeline. Count losses from header.seq.
 *
 * Messages are copied into the caller's buffer as the structs of
 * railnav_channels.h (check header.kind == railnav_sub_kind()).
 */
#ifndef RAILNAV_SUB_H
#define RAILNAV_SUB_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

typedef struct RailnavSub railnav_sub_t;

/* Open the consumer subscription of `channel` of the pipeline described by
 * the TOML file `pipeline_toml`. direct != 0 subscribes to the channel itself
 * (refused unless it is a drop_oldest channel or "health"). NULL on error,
 * with a message in err[err_len]. */
railnav_sub_t *railnav_sub_open(const char *pipeline_toml, const char *channel, int direct,
                                char *err, size_t err_len);

/* RAILNAV_KIND_* carried by the subscription, and sizeof its struct. */
uint16_t railnav_sub_kind(const railnav_sub_t *s);
size_t railnav_sub_msg_size(const railnav_sub_t *s);

/* Copy the next message into buf (at least railnav_sub_msg_size() bytes).
 * 1 = copied, 0 = nothing pending (poll again after a short sleep, e.g.
 * 10 ms), -1 = error (railnav_sub_last_error). Never blocks. */
int railnav_sub_receive(railnav_sub_t *s, void *buf, size_t buf_len);

/* Text of the last error on s (valid until the next call on s). */
const char *railnav_sub_last_error(const railnav_sub_t *s);

void railnav_sub_close(railnav_sub_t *s);

#ifdef __cplusplus
}
#endif

#endif /* RAILNAV_SUB_H */
