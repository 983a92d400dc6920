/* The reply side of a request: the request being answered, the frames sent for it, and the last reply
 * kept for duplicate suppression (SPEC 2.3). */
#ifndef SERES_REPLY_H
#define SERES_REPLY_H
#include <stdint.h>

#include "link.h"

extern uint8_t body[MAX_BODY]; /* the body of the frame being built */

/* duplicate suppression: the last executed request and the reply sent for it */
extern uint8_t cache_raw[MAX_RAW];
extern uint8_t cache_len;
extern uint8_t cache_type;
extern uint16_t cache_seq;
extern uint16_t cache_crc; /* CRC of the request: a true duplicate is the same frame */

extern uint16_t cur_crc;

/* the request being answered */
extern uint8_t cur_type;
extern uint16_t cur_seq;

void send_frame(uint8_t type, uint16_t seq, const uint8_t *b, uint8_t len);
/* A reply to an executed request: sent and remembered for duplicate suppression. */
void reply(uint8_t type, const uint8_t *b, uint8_t len);
/* ERROR for a request that was executed (argument errors): cached like any reply. */
void reply_error(uint8_t code, int16_t detail);
/* ERROR for a frame that was not executed (version, type, length, busy): not cached. */
void send_error(uint8_t code, int16_t detail);
void reply_ack(uint8_t acked);

#endif
