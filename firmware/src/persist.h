/* Settings kept in EEPROM: module id, boot counter, servo pulse-width calibration. */
#ifndef SERES_PERSIST_H
#define SERES_PERSIST_H
#include <stdint.h>
#include "servo.h"

#define EE_MAGIC 0x5E5E
#define EE_LAYOUT 1

typedef struct {
    uint16_t magic;     /* EE_MAGIC */
    uint8_t layout;     /* EE_LAYOUT */
    uint16_t module_id;
    uint16_t boot_count;
    servo_cal_t cal;    /* min_us[2], max_us[2] */
    uint16_t crc;       /* CRC-16/CCITT-FALSE of the bytes above */
} __attribute__((packed)) persist_t;

/* Load (or initialise with defaults when blank/corrupt), count this boot, write back. */
void persist_boot(persist_t *p);

#endif
