/* LOCATE (SPEC 9.2): the on-board localization over the stored model, busy like a SWEEP. */
#ifndef SERES_LOCATE_H
#define SERES_LOCATE_H
#include <stdint.h>

/* b: the 4 argument bytes, copied out of the receive buffer (reused while LOCATE serves the link) */
void do_locate(const uint8_t *b, uint16_t seq);

#endif
