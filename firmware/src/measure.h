/* The measurement requests: MOVE, READ, SWEEP and a plain ABORT's park (SPEC 4.3). */
#ifndef SERES_MEASURE_H
#define SERES_MEASURE_H
#include <stdint.h>

void do_move(const uint8_t *b);
void do_read(const uint8_t *b);
void park_and_ack(void);
/* b: the 15 argument bytes, copied out of the receive buffer (reused while the sweep serves the link) */
void do_sweep(const uint8_t *b, uint16_t seq);

#endif
