#include <avr/eeprom.h>
#include <avr/io.h>
#include <avr/wdt.h>
#include <stddef.h>
#include <util/crc16.h>

#include "config.h"
#include "persist.h"

static uint16_t crc_of(const persist_t *p)
{
    const uint8_t *b = (const uint8_t *)p;
    uint16_t crc = 0xFFFF;
    for (uint8_t i = 0; i < offsetof(persist_t, crc); i++) crc = _crc_xmodem_update(crc, b[i]);
    return crc;
}

static uint8_t cal_ok(const servo_cal_t *c)
{
    for (uint8_t a = 0; a < 2; a++) {
        if (c->min_us[a] < 500 || c->max_us[a] > 2500 || c->max_us[a] - c->min_us[a] < 200) return 0;
    }
    return 1;
}

void persist_boot(persist_t *p)
{
    eeprom_read_block(p, (const void *)0, sizeof *p);
    if (p->magic != EE_MAGIC || p->layout != EE_LAYOUT || p->crc != crc_of(p) || !cal_ok(&p->cal)) {
        p->magic = EE_MAGIC;
        p->layout = EE_LAYOUT;
        p->module_id = DEFAULT_MODULE_ID;
        p->boot_count = 0;
        for (uint8_t a = 0; a < 2; a++) {
            p->cal.min_us[a] = 1000;
            p->cal.max_us[a] = 2000;
        }
    }
    p->boot_count++;
    p->crc = crc_of(p);
    /* byte by byte, feeding the watchdog while each write is busy (~8.5 ms each): after a watchdog reset the
     * watchdog may still run at its shortest timeout until wdt_enable takes effect */
    const uint8_t *b = (const uint8_t *)p;
    for (uint8_t i = 0; i < sizeof *p; i++) {
        while (EECR & _BV(EEWE)) wdt_reset();
        eeprom_update_byte((uint8_t *)(uintptr_t)i, b[i]);
    }
    while (EECR & _BV(EEWE)) wdt_reset();
}
