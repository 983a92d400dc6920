/* 1 ms system tick on Timer3 (CTC, /8) and a cycle stamp with 8-cycle resolution. */
#ifndef SERES_CLOCK_H
#define SERES_CLOCK_H
#include <stdint.h>

void clock_init(void);
uint32_t clock_ms(void);      /* milliseconds since boot */
uint32_t clock_cycles(void);  /* CPU cycles since boot (wraps after ~17.9 min), resolution 8 cycles */
/* Hook called from the tick ISR every millisecond (servo slewing). */
void servo_tick(void);

#endif
