/* The optional on-board compute requests: EIM and BAYES_UPDATE, timed with the cycle stamp. */
#include "bayes.h"
#include "clock.h"
#include "compute.h"
#include "eim.h"
#include "link.h"
#include "mark.h"
#include "proto.h"
#include "reply.h"

void do_eim(const uint8_t *b)
{
    eim_result_t r;
    int16_t in[EIM_READINGS][4];
    for (uint8_t i = 0; i < EIM_READINGS; i++)
        for (uint8_t j = 0; j < 4; j++) in[i][j] = (int16_t)get16(b + 8 * i + 2 * j);
    for (uint8_t i = 0; i < EIM_READINGS; i++) {
        if (in[i][2] <= 0 || in[i][3] <= 0) { reply_error(E_BAD_ARGUMENT, (int16_t)(i * 4 + (in[i][2] <= 0 ? 2 : 3))); return; }
    }
    uint32_t c0 = clock_cycles();
    mark(1);
    eim_solve(in, &r);
    mark(0);
    uint32_t cycles = clock_cycles() - c0;
    put16(body, (uint16_t)r.yaw_cdeg);
    put16(body + 2, (uint16_t)r.pitch_cdeg);
    body[4] = r.points;
    body[5] = r.kept;
    body[6] = r.status;
    put32(body + 7, cycles);
    reply(T_EIM_RESULT, body, 11);
}

void do_bayes_update(const uint8_t *b)
{
    bayes_result_t r;
    int16_t h = (int16_t)get16(b), k = (int16_t)get16(b + 2);
    uint16_t counts = get16(b + 4);
    if (counts > 1023) { reply_error(E_OUT_OF_RANGE, 2); return; }
    uint32_t c0 = clock_cycles();
    mark(1);
    bayes_update(h, k, counts, &r);
    mark(0);
    uint32_t cycles = clock_cycles() - c0;
    body[0] = r.peak_i;
    body[1] = r.peak_j;
    put16(body + 2, r.peak_q16);
    put16(body + 4, r.updates);
    body[6] = r.status;
    put32(body + 7, cycles);
    reply(T_BAYES_RESULT, body, 11);
}
