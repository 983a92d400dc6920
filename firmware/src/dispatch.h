/* The protocol v1 dispatcher: checks a received frame, suppresses duplicates, and runs its request. */
#ifndef SERES_DISPATCH_H
#define SERES_DISPATCH_H
#include <stdint.h>

#include "link.h"
#include "persist.h"

extern persist_t g_ee;              /* the EEPROM settings, loaded at boot */
extern uint8_t rx_raw[MAX_RAW];     /* the received frame (header, body, CRC) */

/* HELLO: cache 1 = the reply to HELLO_REQ (cached), 0 = the boot announcement with seq */
void send_hello(uint16_t seq, uint8_t cache);
/* Dispatch the n-byte frame in rx_raw; busy: a SWEEP or LOCATE is running. */
void handle(uint8_t n, uint8_t busy);

#endif
