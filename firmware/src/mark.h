/* The compute marker pin (MARK_PORT/MARK_BIT, PC7): high while on-board compute runs, for the harness. */
#ifndef SERES_MARK_H
#define SERES_MARK_H
#include <avr/io.h>
#include <stdint.h>

#include "config.h"

static inline void mark(uint8_t on)
{
    if (on) MARK_PORT |= _BV(MARK_BIT);
    else MARK_PORT &= (uint8_t)~_BV(MARK_BIT);
}

#endif
