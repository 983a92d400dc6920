/* The reply side of a request: the request being answered, the frames sent for it, and the last reply
 * kept for duplicate suppression (SPEC 2.3). */
#include <string.h>

#include "link.h"
#include "proto.h"
#include "reply.h"

static uint8_t tx_raw[MAX_RAW];
uint8_t body[MAX_BODY];

/* duplicate suppression: the last executed request and the reply sent for it */
uint8_t cache_raw[MAX_RAW];
uint8_t cache_len;
uint8_t cache_type;
uint16_t cache_seq;
uint16_t cache_crc; /* CRC of the request: a true duplicate is the same frame */

uint16_t cur_crc;

/* the request being answered */
uint8_t cur_type;
uint16_t cur_seq;

void send_frame(uint8_t type, uint16_t seq, const uint8_t *b, uint8_t len)
{
    uint8_t n = link_build(tx_raw, type, seq, b, len);
    link_send_raw(tx_raw, n);
}

/* A reply to an executed request: sent and remembered for duplicate suppression. */
void reply(uint8_t type, const uint8_t *b, uint8_t len)
{
    uint8_t n = link_build(tx_raw, type, cur_seq, b, len);
    link_send_raw(tx_raw, n);
    memcpy(cache_raw, tx_raw, n);
    cache_len = n;
    cache_type = cur_type;
    cache_seq = cur_seq;
    cache_crc = cur_crc;
}

static uint8_t error_body(uint8_t *b, uint8_t code, int16_t detail)
{
    b[0] = code;
    b[1] = cur_type;
    put16(b + 2, cur_seq);
    put16(b + 4, (uint16_t)detail);
    return 6;
}

/* ERROR for a request that was executed (argument errors): cached like any reply. */
void reply_error(uint8_t code, int16_t detail)
{
    uint8_t b[6];
    reply(T_ERROR, b, error_body(b, code, detail));
}

/* ERROR for a frame that was not executed (version, type, length, busy): not cached. */
void send_error(uint8_t code, int16_t detail)
{
    uint8_t b[6];
    send_frame(T_ERROR, cur_seq, b, error_body(b, code, detail));
}

void reply_ack(uint8_t acked)
{
    uint8_t b = acked;
    reply(T_ACK, &b, 1);
}
