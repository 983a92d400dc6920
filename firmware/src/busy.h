/* A long request in progress (SWEEP, LOCATE): its state, and the waits that serve the link meanwhile
 * (HELLO_REQ, PING, STATUS_REQ, ABORT; BUSY for the rest). */
#ifndef SERES_BUSY_H
#define SERES_BUSY_H
#include <stdint.h>

/* the sweep: running (or stopping, until the ABORTs are ACKed), the last SWEEP started (seq and CRC: a
 * duplicate of it is ignored, during and after the sweep, SPEC 2.3), and the ABORTs it owes an ACK */
#define MAX_ABORTS 4
typedef struct {
    uint8_t running;
    uint8_t have_last;
    uint16_t last_seq;
    uint16_t last_crc;
    uint8_t aborts; /* ABORTs received while running (0 = none); at most MAX_ABORTS are remembered */
    uint16_t abort_seq[MAX_ABORTS];
    uint16_t abort_crc[MAX_ABORTS];
} sweep_state_t;
extern sweep_state_t sw;

/* Sleep until the next interrupt (1 ms tick or a received byte). */
void idle(void);
/* Serve the link while a sweep runs (HELLO_REQ, PING, STATUS_REQ, ABORT; BUSY for the rest). */
void service(void);
/* Wait for the servos. serve: 0 = the link waits (MOVE, a plain ABORT's park); 1 = serve it and return
 * at an ABORT (a sweep's slew); 2 = serve it to the end (the park after an aborted sweep). */
void wait_motion(uint8_t serve);
/* Wait ms milliseconds; serve: the link is served, and the wait ends at an ABORT. */
void wait_ms(uint16_t ms, uint8_t serve);
/* End a SWEEP or LOCATE after its last reply: if it was aborted, park the servos (serving the link) and
 * ACK every ABORT it received; then the module is no longer busy. */
void busy_end(void);

#endif
