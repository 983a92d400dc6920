#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#include "clock.h"
#include "config.h"

#define TICK_PRESCALE 8UL
#define TICK_TOP ((F_CPU / TICK_PRESCALE / 1000UL) - 1UL) /* 499: 1 ms */

static volatile uint32_t g_ms;

void clock_init(void)
{
    TCCR3A = 0;
    OCR3A = TICK_TOP;
    TCNT3 = 0;
    TCCR3B = _BV(WGM32) | _BV(CS31); /* mode 4: CTC, TOP = OCR3A; clk/8 */
    ETIMSK |= _BV(OCIE3A);
}

ISR(TIMER3_COMPA_vect)
{
    g_ms++;
    servo_tick();
}

uint32_t clock_ms(void)
{
    uint32_t ms;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { ms = g_ms; }
    return ms;
}

uint32_t clock_cycles(void)
{
    uint32_t ms;
    uint16_t t;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        ms = g_ms;
        t = TCNT3;
        /* a compare match pending but not yet serviced: the tick has happened */
        if ((ETIFR & _BV(OCF3A)) && t < (TICK_TOP / 2)) ms++;
    }
    return ms * (F_CPU / 1000UL) + (uint32_t)t * TICK_PRESCALE;
}
