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

extern volatile uint8_t servo_slewing;

/* The tick: g_ms++ and, only while a servo slews, servo_tick(). Most ticks come while nothing moves (during
 * LOCATE's compute, for one), so the tick saves two registers, not the dozen a C call needs: it is naked,
 * and jumps to the full handler (an ISR of a vector that is never enabled, so it has the C prologue and
 * the reti) only while slewing. */
ISR(TIMER3_COMPC_vect) { servo_tick(); }

ISR(TIMER3_COMPA_vect, ISR_NAKED)
{
    __asm__ volatile("push r24\n\t"
                     "in r24, __SREG__\n\t"
                     "push r24\n\t"
                     "lds r24, g_ms\n\t"
                     "subi r24, 0xFF\n\t" /* + 1, the borrow chain of subtracting -1 */
                     "sts g_ms, r24\n\t"
                     "lds r24, g_ms + 1\n\t"
                     "sbci r24, 0xFF\n\t"
                     "sts g_ms + 1, r24\n\t"
                     "lds r24, g_ms + 2\n\t"
                     "sbci r24, 0xFF\n\t"
                     "sts g_ms + 2, r24\n\t"
                     "lds r24, g_ms + 3\n\t"
                     "sbci r24, 0xFF\n\t"
                     "sts g_ms + 3, r24\n\t"
                     "lds r24, servo_slewing\n\t"
                     "tst r24\n\t"
                     "brne 1f\n\t"
                     "pop r24\n\t"
                     "out __SREG__, r24\n\t"
                     "pop r24\n\t"
                     "reti\n"
                     "1:\tpop r24\n\t"
                     "out __SREG__, r24\n\t"
                     "pop r24\n\t"
                     "jmp __vector_%0" ::"i"(TIMER3_COMPC_vect_num));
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
