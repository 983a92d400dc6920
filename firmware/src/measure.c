/* The measurement requests: MOVE, READ, SWEEP and a plain ABORT's park (SPEC 4.3). */
#include "adc.h"
#include "busy.h"
#include "clock.h"
#include "config.h"
#include "link.h"
#include "measure.h"
#include "proto.h"
#include "reply.h"
#include "servo.h"
#include "settings.h"

static uint8_t in_limits(int16_t cdeg) { return cdeg >= POSE_MIN_CDEG && cdeg <= POSE_MAX_CDEG; }

void do_move(const uint8_t *b)
{
    int16_t yaw = (int16_t)get16(b), pitch = (int16_t)get16(b + 2);
    if (!in_limits(yaw)) { reply_error(E_OUT_OF_RANGE, 0); return; }
    if (!in_limits(pitch)) { reply_error(E_OUT_OF_RANGE, 1); return; }
    servo_set_target(yaw, pitch);
    wait_motion(0);
    wait_ms(cfg_settle, 0);
    put16(body, (uint16_t)servo_reported(AXIS_YAW));
    put16(body + 2, (uint16_t)servo_reported(AXIS_PITCH));
    put32(body + 4, clock_ms());
    reply(T_MOVED, body, 8);
}

void do_read(const uint8_t *b)
{
    uint8_t face = b[0];
    uint16_t n = get16(b + 1);
    if (face >= DOCK_FACES) { reply_error(E_BAD_ARGUMENT, 0); return; }
    if (n == 0 || n > MAX_READ_N) { reply_error(E_BAD_ARGUMENT, 1); return; }
    body[0] = face;
    put32(body + 1, clock_ms());
    if (n <= MAX_RAW_READ) {
        for (uint8_t i = 0; i < n; i++) put16(body + 5 + 2 * i, adc_sample(face, cfg_avg));
        reply(T_READING_RAW, body, (uint8_t)(5 + 2 * n));
        return;
    }
    uint32_t sum = 0, sum_sq = 0;
    uint16_t mn = 0xFFFF, mx = 0;
    for (uint16_t i = 0; i < n; i++) {
        uint16_t s = adc_sample(face, cfg_avg);
        sum += s;
        sum_sq += (uint32_t)s * s;
        if (s < mn) mn = s;
        if (s > mx) mx = s;
    }
    put16(body + 5, n);
    put32(body + 7, sum);
    put32(body + 11, sum_sq);
    put16(body + 15, mn);
    put16(body + 17, mx);
    reply(T_READING_STATS, body, 19);
}

void park_and_ack(void)
{
    servo_set_target(0, 0);
    wait_motion(0);
    reply_ack(T_ABORT);
}

void do_sweep(const uint8_t *b, uint16_t seq)
{
    uint8_t axis = b[0], face = b[1];
    int16_t start = (int16_t)get16(b + 2), stop = (int16_t)get16(b + 4), step = (int16_t)get16(b + 6);
    int16_t other = (int16_t)get16(b + 8);
    uint8_t samples = b[10];
    uint16_t settle = get16(b + 11), first = get16(b + 13);
    int32_t span = (int32_t)stop - start;

    /* argument errors are replies to an executed request: cached (SPEC 2.3), as everywhere else */
    if (axis > 1) { reply_error(E_BAD_ARGUMENT, 0); return; }
    if (face >= DOCK_FACES) { reply_error(E_BAD_ARGUMENT, 1); return; }
    if (step == 0 || (span > 0 && step < 0) || (span < 0 && step > 0)) { reply_error(E_BAD_ARGUMENT, 2); return; }
    if (samples == 0 || samples > MAX_SWEEP_SAMPLES) { reply_error(E_BAD_ARGUMENT, 6); return; }
    uint16_t points = (uint16_t)(span / step + 1);
    int16_t last = (int16_t)(start + (int32_t)(points - 1) * step);
    if (!in_limits(start) || !in_limits(last)) { reply_error(E_OUT_OF_RANGE, axis); return; }
    if (!in_limits(other)) { reply_error(E_OUT_OF_RANGE, (int16_t)(1 - axis)); return; }

    /* the SWEEP is now the last executed request: it has no cached reply, and a duplicate of it is
     * ignored from now on (have_last), during the sweep and after it */
    cache_len = 0;
    sw.have_last = 1;
    sw.last_seq = seq;
    sw.last_crc = cur_crc;
    sw.running = 1;
    sw.aborts = 0;
    uint16_t sent = 0;
    for (uint16_t i = 0; i < points && !sw.aborts; i++) {
        int16_t pose = (int16_t)(start + (int32_t)i * step);
        if (axis == AXIS_YAW) servo_set_target(pose, other);
        else servo_set_target(other, pose);
        wait_motion(1);
        if (sw.aborts) break;
        wait_ms(settle, 1);
        if (sw.aborts) break;
        uint8_t *p = body;
        put16(p, (uint16_t)(first + i));
        put16(p + 2, (uint16_t)servo_reported(AXIS_YAW));
        put16(p + 4, (uint16_t)servo_reported(AXIS_PITCH));
        p[6] = face;
        put32(p + 7, clock_ms());
        for (uint8_t s = 0; s < samples && !sw.aborts; s++) {
            put16(p + 11 + 2 * s, adc_sample(face, cfg_avg));
            service(); /* an ABORT here drops this point: no SAMPLE after an ABORT (SPEC 4.3) */
        }
        if (sw.aborts) break;
        send_frame(T_SAMPLE, seq, p, (uint8_t)(11 + 2 * samples));
        sent++;
    }
    put16(body, points);
    put16(body + 2, sent);
    body[4] = sent < points ? SWEEP_ABORTED : SWEEP_COMPLETE;
    send_frame(T_DONE, seq, body, 5);
    busy_end();
}
