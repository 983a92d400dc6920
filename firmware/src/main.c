/* SeReS module reference firmware: protocol v1 dispatcher, MOVE / READ / SWEEP, optional EIM & Bayes. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <string.h>

#include "adc.h"
#include "bayes.h"
#include "clock.h"
#include "config.h"
#include "eim.h"
#include "link.h"
#include "model.h"
#include "onboard.h"
#include "persist.h"
#include "proto.h"
#include "schema.h" /* SCHEMA_HASH, generated from protocol/vectors.json */
#include "servo.h"
#include <math.h>

static persist_t g_ee;
static uint16_t cfg_speed = DEFAULT_SERVO_SPEED;
static uint16_t cfg_settle = DEFAULT_SETTLE_MS;
static uint8_t cfg_avg = DEFAULT_ADC_AVERAGING;

static uint8_t rx_raw[MAX_RAW];
static uint8_t tx_raw[MAX_RAW];
static uint8_t body[MAX_BODY];

/* duplicate suppression: the last executed request and the reply sent for it */
static uint8_t cache_raw[MAX_RAW];
static uint8_t cache_len;
static uint8_t cache_type;
static uint16_t cache_seq;
static uint16_t cache_crc; /* CRC of the request: a true duplicate is the same frame */

static uint16_t cur_crc;

/* the request being answered */
static uint8_t cur_type;
static uint16_t cur_seq;

/* the sweep: running (or stopping, until the ABORTs are ACKed), the last SWEEP started (seq and CRC: a
 * duplicate of it is ignored, during and after the sweep, SPEC 2.3), and the ABORTs it owes an ACK */
#define MAX_ABORTS 4
static struct {
    uint8_t running;
    uint8_t have_last;
    uint16_t last_seq;
    uint16_t last_crc;
    uint8_t aborts; /* ABORTs received while running (0 = none); at most MAX_ABORTS are remembered */
    uint16_t abort_seq[MAX_ABORTS];
    uint16_t abort_crc[MAX_ABORTS];
} sw;

/* -------------------------------------------------------------------------------------------- */
static void idle(void)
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

static void send_frame(uint8_t type, uint16_t seq, const uint8_t *b, uint8_t len)
{
    uint8_t n = link_build(tx_raw, type, seq, b, len);
    link_send_raw(tx_raw, n);
}

/* A reply to an executed request: sent and remembered for duplicate suppression. */
static void reply(uint8_t type, const uint8_t *b, uint8_t len)
{
    uint8_t n = link_build(tx_raw, type, cur_seq, b, len);
    link_send_raw(tx_raw, n);
    memcpy(cache_raw, tx_raw, n);
    cache_len = n;
    cache_type = cur_type;
    cache_seq = cur_seq;
    cache_crc = cur_crc;
}

static uint8_t error_body(uint8_t *b, uint8_t code, int16_t detail)
{
    b[0] = code;
    b[1] = cur_type;
    put16(b + 2, cur_seq);
    put16(b + 4, (uint16_t)detail);
    return 6;
}

/* ERROR for a request that was executed (argument errors): cached like any reply. */
static void reply_error(uint8_t code, int16_t detail)
{
    uint8_t b[6];
    reply(T_ERROR, b, error_body(b, code, detail));
}

/* ERROR for a frame that was not executed (version, type, length, busy): not cached. */
static void send_error(uint8_t code, int16_t detail)
{
    uint8_t b[6];
    send_frame(T_ERROR, cur_seq, b, error_body(b, code, detail));
}

static void reply_ack(uint8_t acked)
{
    uint8_t b = acked;
    reply(T_ACK, &b, 1);
}

static void send_hello(uint16_t seq, uint8_t cache)
{
    uint8_t *b = body;
    b[0] = PROTOCOL_VERSION;
    put32(b + 1, SCHEMA_HASH);
    b[5] = FW_MAJOR;
    b[6] = FW_MINOR;
    b[7] = FW_PATCH;
    put16(b + 8, g_ee.module_id);
    b[10] = ADC_BITS;
    put16(b + 11, (uint16_t)POSE_MIN_CDEG);
    put16(b + 13, (uint16_t)POSE_MAX_CDEG);
    put16(b + 15, (uint16_t)POSE_MIN_CDEG);
    put16(b + 17, (uint16_t)POSE_MAX_CDEG);
    b[19] = DOCK_FACES;
    put16(b + 20, g_ee.boot_count);
    if (cache) reply(T_HELLO, b, 22); /* 22 bytes, SPEC 4.2 */
    else send_frame(T_HELLO, seq, b, 22);
}

static uint8_t in_limits(int16_t cdeg) { return cdeg >= POSE_MIN_CDEG && cdeg <= POSE_MAX_CDEG; }

static void mark(uint8_t on)
{
    if (on) MARK_PORT |= _BV(MARK_BIT);
    else MARK_PORT &= (uint8_t)~_BV(MARK_BIT);
}

/* -------------------------------------------------------------------------------------------- */
static void handle(uint8_t n, uint8_t busy);

/* Serve the link while a sweep runs (HELLO_REQ, PING, STATUS_REQ, ABORT; BUSY for the rest). */
static void service(void)
{
    uint8_t n;
    wdt_reset();
    while ((n = link_poll(rx_raw)) != 0) handle(n, 1);
}

/* Wait for the servos. serve: 0 = the link waits (MOVE, a plain ABORT's park); 1 = serve it and return
 * at an ABORT (a sweep's slew); 2 = serve it to the end (the park after an aborted sweep). */
static void wait_motion(uint8_t serve)
{
    while (servo_moving()) {
        if (serve) {
            service();
            if (sw.aborts && serve == 1) return;
        }
        idle();
    }
}

static void wait_ms(uint16_t ms, uint8_t serve)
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

static void do_move(const uint8_t *b)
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

static void do_read(const uint8_t *b)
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

static void park_and_ack(void)
{
    servo_set_target(0, 0);
    wait_motion(0);
    reply_ack(T_ABORT);
}

static void do_sweep(const uint8_t *b, uint16_t seq)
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

static void do_status(void)
{
    uint8_t *b = body;
    put16(b, (uint16_t)servo_reported(AXIS_YAW));
    put16(b + 2, (uint16_t)servo_reported(AXIS_PITCH));
    b[4] = sw.running;
    put32(b + 5, clock_ms());
    put32(b + 9, g_link.frames_rx);
    put32(b + 13, g_link.frames_tx);
    put32(b + 17, g_link.crc_errors);
    put32(b + 21, g_link.framing_errors);
    put32(b + 25, link_overruns());
    put32(b + 29, g_link.unknown_types);
    reply(T_STATUS, b, 33);
}

static int32_t config_value(uint8_t key)
{
    switch (key) {
    case K_SERVO_SPEED: return cfg_speed;
    case K_SETTLE_MS: return cfg_settle;
    default: return cfg_avg;
    }
}

static void reply_config(uint8_t key)
{
    body[0] = key;
    put32(body + 1, (uint32_t)config_value(key));
    reply(T_CONFIG, body, 5);
}

static void do_config_set(const uint8_t *b)
{
    uint8_t key = b[0];
    int32_t v = (int32_t)get32(b + 1);
    switch (key) {
    case K_SERVO_SPEED:
        if (v < SERVO_SPEED_MIN || v > SERVO_SPEED_MAX) { reply_error(E_OUT_OF_RANGE, key); return; }
        cfg_speed = (uint16_t)v;
        servo_set_speed(cfg_speed);
        break;
    case K_SETTLE_MS:
        if (v < 0 || v > SETTLE_MS_MAX) { reply_error(E_OUT_OF_RANGE, key); return; }
        cfg_settle = (uint16_t)v;
        break;
    case K_ADC_AVERAGING:
        if (v < 1 || v > ADC_AVERAGING_MAX) { reply_error(E_OUT_OF_RANGE, key); return; }
        cfg_avg = (uint8_t)v;
        break;
    default: reply_error(E_BAD_ARGUMENT, key); return;
    }
    reply_config(key);
}

static void do_eim(const uint8_t *b)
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

static void do_bayes_update(const uint8_t *b)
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

/* ---- the model store and LOCATE (SPEC 9.1, 9.2) ----------------------------------------------- */
static void reply_model(model_err_t e, uint8_t acked)
{
    if (e) reply_error((uint8_t)(e >> 8), (int16_t)(e & 0xFF));
    else reply_ack(acked);
}

/* LOCATE's link check once per candidate: serve the link, stop the choice at an ABORT */
static uint8_t locate_poll(void)
{
    service();
    return sw.aborts != 0;
}

static void do_locate(const uint8_t *b, uint16_t seq)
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
    if (sw.aborts) {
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

/* Body size of each request type; -1 unknown, -2 optional and not implemented, -3 MODEL_CHUNK (5..64). */
static int8_t request_len(uint8_t t)
{
    switch (t) {
    case T_HELLO_REQ: return 1;
    case T_PING: return 4;
    case T_MOVE: return 4;
    case T_READ: return 3;
    case T_SWEEP: return 15;
    case T_ABORT: return 0;
    case T_STATUS_REQ: return 0;
    case T_CONFIG_GET: return 1;
    case T_CONFIG_SET: return 5;
    case T_CAPS_REQ: return 0;
    case T_EIM: return 24;
    case T_BAYES_RESET: return 0;
    case T_BAYES_MODEL: return BAYES_MODEL_LEN;
    case T_BAYES_UPDATE: return 6;
    case T_BAYES_GET: return 1;
    case T_MODEL_BEGIN: return 9;
    case T_MODEL_CHUNK: return -3;
    case T_MODEL_COMMIT: return 2;
    case T_MODEL_INFO_REQ: return 0;
    case T_LOCATE: return 4;
#ifdef SERES_TEST_HOOKS
    case T_STALL: return 0;
#endif
    default: return (t >= 0x10 && t <= 0x1F) ? -2 : -1;
    }
}

static void handle(uint8_t n, uint8_t busy)
{
    uint8_t type = rx_raw[1];
    uint16_t seq = get16(rx_raw + 2);
    const uint8_t *b = rx_raw + HDR_SIZE;
    uint8_t blen = (uint8_t)(n - HDR_SIZE - CRC_SIZE);
    cur_type = type;
    cur_seq = seq;
    cur_crc = get16(rx_raw + n - CRC_SIZE);

    if (rx_raw[0] != PROTOCOL_VERSION) { send_error(E_BAD_VERSION, PROTOCOL_VERSION); return; }
    int8_t want = (type & 0x80) ? -1 : request_len(type);
    if (want == -1) {
        g_link.unknown_types++;
        send_error(E_UNKNOWN_TYPE, 0);
        return;
    }
    if (want == -2) { send_error(E_NOT_SUPPORTED, 0); return; }
    if (want == -3) {
        if (blen < 4) { send_error(E_BAD_LENGTH, 4); return; } /* header of MODEL_CHUNK; the data may be empty */
    } else if (blen != (uint8_t)want) { send_error(E_BAD_LENGTH, want); return; }

    if (type == T_SWEEP || type == T_LOCATE) {
        if (sw.have_last && seq == sw.last_seq && cur_crc == sw.last_crc) return; /* duplicate: ignored */
    } else if (cache_len && type == cache_type && seq == cache_seq && cur_crc == cache_crc) {
        link_send_raw(cache_raw, cache_len); /* duplicate: re-send, do not execute again */
        return;
    }
    if (busy) {
        if (type == T_ABORT) {
            for (uint8_t k = 0; k < sw.aborts; k++)
                if (sw.abort_seq[k] == seq && sw.abort_crc[k] == cur_crc) return; /* duplicate: ACK follows */
            if (sw.aborts < MAX_ABORTS) {
                sw.abort_seq[sw.aborts] = seq;
                sw.abort_crc[sw.aborts] = cur_crc;
                sw.aborts++;
            }
            return; /* DONE, park and ACK follow from the sweep loop */
        }
        if (type != T_HELLO_REQ && type != T_PING && type != T_STATUS_REQ && type != T_CAPS_REQ) {
            send_error(E_BUSY, 0);
            return;
        }
    }

    switch (type) {
    case T_HELLO_REQ:
        if (b[0] != PROTOCOL_VERSION) reply_error(E_BAD_VERSION, PROTOCOL_VERSION);
        else send_hello(seq, 1);
        break;
    case T_PING:
        memcpy(body, b, 4);
        put32(body + 4, clock_ms());
        reply(T_PONG, body, 8);
        break;
    case T_MOVE: do_move(b); break;
    case T_READ: do_read(b); break;
    case T_SWEEP: {
        uint8_t args[15];
        memcpy(args, b, sizeof args); /* rx_raw is reused while the sweep serves the link */
        do_sweep(args, seq);
        break;
    }
    case T_ABORT: park_and_ack(); break;
    case T_STATUS_REQ: do_status(); break;
    case T_CONFIG_GET:
        if (b[0] < K_SERVO_SPEED || b[0] > K_ADC_AVERAGING) reply_error(E_BAD_ARGUMENT, b[0]);
        else reply_config(b[0]);
        break;
    case T_CONFIG_SET: do_config_set(b); break;
    case T_CAPS_REQ:
        put32(body, CAPS_TYPES_LO);
        put32(body + 4, 0);
        reply(T_CAPS, body, 8);
        break;
    case T_EIM: do_eim(b); break;
    case T_BAYES_RESET:
        bayes_reset();
        reply_ack(T_BAYES_RESET);
        break;
    case T_BAYES_MODEL: {
        int8_t bad = bayes_set_model(b);
        if (bad >= 0) reply_error(E_OUT_OF_RANGE, bad);
        else reply_ack(T_BAYES_MODEL);
        break;
    }
    case T_BAYES_UPDATE: do_bayes_update(b); break;
    case T_MODEL_BEGIN: reply_model(model_begin(get16(b), get16(b + 2), get32(b + 4), b[8]), T_MODEL_BEGIN); break;
    case T_MODEL_CHUNK: reply_model(model_chunk(get16(b), get16(b + 2), b + 4, (uint8_t)(blen - 4)), T_MODEL_CHUNK); break;
    case T_MODEL_COMMIT: reply_model(model_commit(get16(b)), T_MODEL_COMMIT); break;
    case T_MODEL_INFO_REQ:
        model_info(body);
        reply(T_MODEL_INFO, body, 10);
        break;
    case T_LOCATE: {
        uint8_t args[4];
        memcpy(args, b, sizeof args); /* rx_raw is reused while LOCATE serves the link */
        do_locate(args, seq);
        break;
    }
    case T_BAYES_GET:
        if (b[0] >= BAYES_N) { reply_error(E_BAD_ARGUMENT, 0); break; }
        body[0] = b[0];
        bayes_get_row(b[0], body + 1);
        reply(T_BAYES_ROW, body, 1 + 2 * BAYES_N);
        break;
#ifdef SERES_TEST_HOOKS
    case T_STALL:
        /* test hook (test image only): acknowledge, then stall the main loop so the watchdog resets the module */
        reply_ack(T_STALL);
        cli();
        for (;;) {
        }
#endif
    }
}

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
