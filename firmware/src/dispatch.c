/* The protocol v1 dispatcher: checks a received frame, suppresses duplicates, and runs its request;
 * HELLO, PING, STATUS, CAPS, BAYES_*, and the model store are answered here. */
#include <avr/interrupt.h>
#include <string.h>

#include "bayes.h"
#include "busy.h"
#include "clock.h"
#include "compute.h"
#include "config.h"
#include "dispatch.h"
#include "link.h"
#include "locate.h"
#include "measure.h"
#include "model.h"
#include "persist.h"
#include "proto.h"
#include "reply.h"
#include "schema.h" /* SCHEMA_HASH, generated from protocol/vectors.json */
#include "servo.h"
#include "settings.h"

persist_t g_ee;

uint8_t rx_raw[MAX_RAW];

void send_hello(uint16_t seq, uint8_t cache)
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

/* ---- the model store (SPEC 9.1; LOCATE, 9.2, is locate.c) ---------------------------------------- */
static void reply_model(model_err_t e, uint8_t acked)
{
    if (e) reply_error((uint8_t)(e >> 8), (int16_t)(e & 0xFF));
    else reply_ack(acked);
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

void handle(uint8_t n, uint8_t busy)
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
