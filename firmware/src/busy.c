/* A long request in progress (SWEEP, LOCATE): its state, and the waits that serve the link meanwhile. */
#include <avr/interrupt.h>
#include <avr/sleep.h>
#include <avr/wdt.h>

#include "busy.h"
#include "clock.h"
#include "dispatch.h"
#include "link.h"
#include "proto.h"
#include "reply.h"
#include "servo.h"

sweep_state_t sw;

void idle(void)
{
    /* Sleep until the next interrupt (1 ms tick or a received byte). SEI delays one instruction,
     * so nothing can slip between it and SLEEP. */
    wdt_reset();
    set_sleep_mode(SLEEP_MODE_IDLE);
    cli();
    if (link_rx_pending()) {
        sei();
        return;
    }
    sleep_enable();
    sei();
    sleep_cpu();
    sleep_disable();
}

/* Serve the link while a sweep runs (HELLO_REQ, PING, STATUS_REQ, ABORT; BUSY for the rest). */
void service(void)
{
    uint8_t n;
    wdt_reset();
    while ((n = link_poll(rx_raw)) != 0) handle(n, 1);
}

/* Wait for the servos. serve: 0 = the link waits (MOVE, a plain ABORT's park); 1 = serve it and return
 * at an ABORT (a sweep's slew); 2 = serve it to the end (the park after an aborted sweep). */
void wait_motion(uint8_t serve)
{
    while (servo_moving()) {
        if (serve) {
            service();
            if (sw.aborts && serve == 1) return;
        }
        idle();
    }
}

void wait_ms(uint16_t ms, uint8_t serve)
{
    uint32_t t0 = clock_ms();
    while ((uint32_t)(clock_ms() - t0) < ms) {
        if (serve) {
            service();
            if (sw.aborts) return;
        }
        idle();
    }
}

void busy_end(void)
{
    if (sw.aborts) {
        /* still busy while parking: the link is served, a duplicate ABORT is ignored (its ACK follows) */
        servo_set_target(0, 0);
        wait_motion(2);
        for (uint8_t k = 0; k < sw.aborts; k++) {
            cur_type = T_ABORT;
            cur_seq = sw.abort_seq[k];
            cur_crc = sw.abort_crc[k];
            reply_ack(T_ABORT);
        }
        sw.aborts = 0;
    }
    sw.running = 0;
}
