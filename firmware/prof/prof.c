/* The LOCATE kernel profiler's image (firmware/prof/profile.py): the firmware's onboard.c, model.c and the
 * 1 ms tick (clock.c, servo.c) on the ATmega128, replaying a generated sequence of (pose, reading) steps
 * (seq.h: a fresh belief every SEQ_RESET steps). PORTA marks the spans: 1..2 the policy (ob_choose),
 * 3..4 the update (ob_pose + ob_update, as locate.c times it). After each step it keeps the chosen candidate
 * and the CRC-16 of the belief, which the host compares with protocol/onboard.py. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <util/crc16.h>

#include "clock.h"
#include "model.h"
#include "onboard.h"
#include "seq.h"

uint8_t chosen[NSEQ];
uint16_t bcrc[NSEQ];

int main(void)
{
    DDRA = 0xFF;
    clock_init();
    sei();
    model_boot();
    ob_model_t mdl;
    ob_pose_t ps;
    ob_load(&mdl, model_base(0), SEQ_SAMPLES);
    PORTA = 9;
    for (uint8_t k = 0; k < NSEQ; k++) {
        if (k % SEQ_RESET == 0) ob_reset();
        float score;
        PORTA = 1;
        chosen[k] = ob_choose(&mdl, &ps, &score, 0);
        PORTA = 2;
        PORTA = 3;
        ob_pose(&ps, SEQ[k][0], SEQ[k][1]);
        ob_update(&mdl, &ps, (uint16_t)SEQ[k][2]);
        PORTA = 4;
        uint16_t c = 0xFFFF;
        for (uint16_t i = 0; i < BAYES_N * BAYES_N; i++) {
            c = _crc_xmodem_update(c, (uint8_t)bel[i]);
            c = _crc_xmodem_update(c, (uint8_t)(bel[i] >> 8));
        }
        bcrc[k] = c;
    }
    cli();
    sleep_enable();
    sleep_cpu();
    return 0;
}
