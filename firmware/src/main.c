/* SeReS module reference firmware: boot and the main loop (protocol v1, MOVE / READ / SWEEP, optional
 * EIM & Bayes, LOCATE; the requests are dispatched by dispatch.c). */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/wdt.h>

#include "adc.h"
#include "bayes.h"
#include "busy.h"
#include "clock.h"
#include "config.h"
#include "dispatch.h"
#include "link.h"
#include "mark.h"
#include "model.h"
#include "persist.h"
#include "servo.h"
#include "settings.h"

/* -------------------------------------------------------------------------------------------- */
int main(void)
{
    MCUCSR = 0; /* clear the reset cause */
    wdt_enable(WDTO_500MS);

    MARK_DDR |= _BV(MARK_BIT);
    mark(0);
    persist_boot(&g_ee);
    model_boot();
    servo_set_speed(cfg_speed);
    servo_init(&g_ee.cal, 0, 0);
    adc_init();
    bayes_reset();
    clock_init();
    link_init();
    sei();

    send_hello(0, 0); /* boot announcement, seq 0 */

    for (;;) {
        uint8_t n = link_poll(rx_raw);
        if (n) handle(n, 0);
        else idle();
    }
}
