/* LOCATE (SPEC 9.2): the on-board localization over the stored model, busy like a SWEEP. */
#include <math.h>

#include "adc.h"
#include "busy.h"
#include "clock.h"
#include "link.h"
#include "locate.h"
#include "mark.h"
#include "model.h"
#include "onboard.h"
#include "proto.h"
#include "reply.h"
#include "servo.h"
#include "settings.h"

/* LOCATE's link check once per candidate: serve the link, stop the choice at an ABORT */
static uint8_t locate_poll(void)
{
    service();
    return sw.aborts != 0;
}

void do_locate(const uint8_t *b, uint16_t seq)
{
    uint8_t maxr = b[0], n = b[1];
    uint16_t thr = get16(b + 2);
    uint32_t crc = 0;
    if (maxr < 1 || maxr > 40) { reply_error(E_BAD_ARGUMENT, 0); return; }
    if (n < 1 || n > 64) { reply_error(E_BAD_ARGUMENT, 1); return; }
    if (thr == 0) { reply_error(E_BAD_ARGUMENT, 2); return; }
    uint16_t base = model_base(&crc);
    if (!base) { reply_error(E_BAD_ARGUMENT, 3); return; }
    ob_model_t mdl;
    ob_pose_t ps;
    ob_summary_t s;
    ob_load(&mdl, base, n);
    ob_reset();
    /* never replayed, as a SWEEP (SPEC 2.3): no cached reply, a duplicate is ignored */
    cache_len = 0;
    sw.have_last = 1;
    sw.last_seq = seq;
    sw.last_crc = cur_crc;
    sw.running = 1;
    sw.aborts = 0;
    uint8_t readings = 0;
    while (readings < maxr) {
        float score;
        uint32_t c0 = clock_cycles();
        mark(1);
        uint8_t cand = ob_choose(&mdl, &ps, &score, locate_poll);
        mark(0);
        uint32_t pc = clock_cycles() - c0;
        if (cand == 0xFF || sw.aborts) break;
        servo_set_target(ob_cand_yaw(cand), ob_cand_pitch(cand));
        wait_motion(1);
        if (sw.aborts) break;
        wait_ms(cfg_settle, 1);
        if (sw.aborts) break;
        int16_t ry = servo_reported(AXIS_YAW), rp = servo_reported(AXIS_PITCH);
        uint16_t sum = 0;
        for (uint8_t k = 0; k < n && !sw.aborts; k++) {
            sum += adc_sample(0, cfg_avg);
            service();
        }
        if (sw.aborts) break;
        uint16_t b16 = (uint16_t)((16UL * sum + n / 2) / n);
        c0 = clock_cycles();
        mark(1);
        ob_pose(&ps, ry, rp);
        ob_update(&mdl, &ps, b16);
        mark(0);
        uint32_t uc = clock_cycles() - c0;
        readings++;
        ob_summary(&s);
        float g = 500.0f * logf(1.0f + score / 16.0f);
        uint8_t *p = body;
        p[0] = readings;
        p[1] = cand;
        put16(p + 2, (uint16_t)ry);
        put16(p + 4, (uint16_t)rp);
        put16(p + 6, sum);
        p[8] = s.peak_i;
        p[9] = s.peak_j;
        put16(p + 10, s.peak_q16);
        put16(p + 12, s.none_q16);
        put16(p + 14, g >= 65535.0f ? 65535U : (uint16_t)g);
        put32(p + 16, pc);
        put32(p + 20, uc);
        send_frame(T_LOCATE_STEP, seq, p, 24);
        if (s.none_q16 >= 64880U || s.peak_q16 >= thr) break;
    }
    ob_summary(&s);
    body[0] = sw.aborts ? 3 : s.none_q16 > 32768U ? 1 : s.peak_q16 >= thr ? 0 : 2;
    body[1] = readings;
    body[2] = s.peak_i;
    body[3] = s.peak_j;
    put16(body + 4, s.peak_q16);
    put16(body + 6, s.none_q16);
    put32(body + 8, crc);
    send_frame(T_LOCATE_RESULT, seq, body, 12);
    busy_end();
}
