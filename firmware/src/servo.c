#include <avr/io.h>
#include <util/atomic.h>

#include "clock.h"
#include "config.h"
#include "servo.h"

#define PWM_PRESCALE 8UL
#define US_PER_TICK 2 /* 4 MHz / 8 = 500 kHz */
#define PWM_TOP ((F_CPU / PWM_PRESCALE / 50UL) - 1UL) /* 9999: 20 ms */

/* Positions in units of 1/1024 centidegree so the 1 ms slew step needs no division. */
static volatile int32_t pos_q[2], target_q[2];
static volatile int32_t step_q; /* per ms */
volatile uint8_t servo_slewing; /* read by the tick ISR (clock.c) */
#define moving servo_slewing
/* ticks * 65536 = off_q16[axis] + cdeg * slope_q16[axis] */
static int32_t off_q16[2], slope_q16[2];
static servo_cal_t cal_;
static volatile uint16_t ticks_now[2];

static uint16_t cdeg_to_ticks(uint8_t axis, int16_t cdeg)
{
    int32_t x = off_q16[axis] + (int32_t)cdeg * slope_q16[axis];
    return (uint16_t)((x + 32768L) >> 16);
}

static void apply(uint8_t axis, uint16_t ticks)
{
    ticks_now[axis] = ticks;
    /* pulse = (OCR1x + 1) timer ticks; OCR1x is double-buffered in PWM modes */
    if (axis == AXIS_YAW) OCR1A = ticks - 1;
    else OCR1B = ticks - 1;
}

static int16_t q_to_cdeg(int32_t q) { return (int16_t)((q + 512) >> 10); }

void servo_init(const servo_cal_t *cal, int16_t yaw_cdeg, int16_t pitch_cdeg)
{
    cal_ = *cal;
    for (uint8_t a = 0; a < 2; a++) {
        int32_t span = (int32_t)cal->max_us[a] - cal->min_us[a];    /* us per 100 deg */
        /* ticks at cdeg = (min_us + (cdeg + 5000) * span / 10000) / 2 */
        slope_q16[a] = (span * 65536L + 10000L) / (10000L * US_PER_TICK);
        off_q16[a] = ((int32_t)cal->min_us[a] * 65536L) / US_PER_TICK + 5000L * slope_q16[a];
    }
    pos_q[0] = target_q[0] = (int32_t)yaw_cdeg << 10;
    pos_q[1] = target_q[1] = (int32_t)pitch_cdeg << 10;
    ICR1 = PWM_TOP;
    TCNT1 = 0;
    /* mode 14: fast PWM, TOP = ICR1; non-inverting on OC1A/OC1B (set at BOTTOM, clear on match) */
    TCCR1A = _BV(COM1A1) | _BV(COM1B1) | _BV(WGM11);
    TCCR1B = _BV(WGM13) | _BV(WGM12) | _BV(CS11);
    apply(AXIS_YAW, cdeg_to_ticks(AXIS_YAW, yaw_cdeg));
    apply(AXIS_PITCH, cdeg_to_ticks(AXIS_PITCH, pitch_cdeg));
    DDRB |= _BV(PB5) | _BV(PB6);
}

void servo_set_speed(uint16_t cdeg_per_s)
{
    int32_t s = ((int32_t)cdeg_per_s * 1024L + 500L) / 1000L; /* (1/1024 cdeg) per ms */
    if (s < 1) s = 1;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { step_q = s; }
}

void servo_set_target(int16_t yaw_cdeg, int16_t pitch_cdeg)
{
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        target_q[0] = (int32_t)yaw_cdeg << 10;
        target_q[1] = (int32_t)pitch_cdeg << 10;
        moving = (target_q[0] != pos_q[0]) || (target_q[1] != pos_q[1]);
    }
}

uint8_t servo_moving(void) { return moving; }

/* 1 ms tick (Timer3 ISR context). */
void servo_tick(void)
{
    if (!moving) return;
    uint8_t still = 1;
    for (uint8_t a = 0; a < 2; a++) {
        int32_t d = target_q[a] - pos_q[a];
        if (d == 0) continue;
        if (d > step_q) d = step_q;
        else if (d < -step_q) d = -step_q;
        pos_q[a] += d;
        if (pos_q[a] != target_q[a]) still = 0;
        uint16_t t = cdeg_to_ticks(a, q_to_cdeg(pos_q[a]));
        if (t != ticks_now[a]) apply(a, t);
    }
    if (still) moving = 0;
}

int16_t servo_reported(uint8_t axis)
{
    uint16_t t;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { t = ticks_now[axis]; }
    int32_t us = (int32_t)t * US_PER_TICK;
    int32_t span = (int32_t)cal_.max_us[axis] - cal_.min_us[axis];
    int32_t num = (us - cal_.min_us[axis]) * 10000L;
    /* round to nearest */
    int32_t c = (num >= 0 ? num + span / 2 : num - span / 2) / span - 5000L;
    return (int16_t)c;
}
