/* The run-time settings (CONFIG_GET / CONFIG_SET): servo speed, settle time, ADC averaging. */
#include "config.h"
#include "link.h"
#include "proto.h"
#include "reply.h"
#include "servo.h"
#include "settings.h"

uint16_t cfg_speed = DEFAULT_SERVO_SPEED;
uint16_t cfg_settle = DEFAULT_SETTLE_MS;
uint8_t cfg_avg = DEFAULT_ADC_AVERAGING;

static int32_t config_value(uint8_t key)
{
    switch (key) {
    case K_SERVO_SPEED: return cfg_speed;
    case K_SETTLE_MS: return cfg_settle;
    default: return cfg_avg;
    }
}

void reply_config(uint8_t key)
{
    body[0] = key;
    put32(body + 1, (uint32_t)config_value(key));
    reply(T_CONFIG, body, 5);
}

void do_config_set(const uint8_t *b)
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
