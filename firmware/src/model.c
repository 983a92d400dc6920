#include <avr/eeprom.h>
#include <avr/io.h>
#include <avr/wdt.h>
#include <util/crc16.h>

#include "link.h"
#include "model.h"
#include "proto.h"

/* EEPROM map: persist_t at 0; directory records at 64 and 80; slots at 128 and 2028 (up to 3928). */
#define REC_ADDR(s) ((uint16_t)(64 + 16 * (s)))
#define SLOT_ADDR(s) ((uint16_t)(128 + MODEL_MAX * (s)))
#define REC_MAGIC 0x4D52
#define IMG_MAGIC 0x4D53
#define REC_LEN 12 /* magic u16, generation u16, size u16, crc32 u32, crc16 u16 */

static int8_t active = -1;
static struct {
    uint16_t tag, size;
    uint32_t crc;
    uint8_t slot, open;
} up;

static uint8_t rd(uint16_t a) { return eeprom_read_byte((const uint8_t *)a); }
static uint16_t rd16(uint16_t a) { return (uint16_t)rd(a) | ((uint16_t)rd(a + 1) << 8); }

/* One byte, only if it changes; waits (watchdog fed) while the previous write is busy (~8.5 ms). */
static void wr(uint16_t a, uint8_t v)
{
    if (rd(a) == v) return;
    while (EECR & _BV(EEWE)) wdt_reset();
    eeprom_write_byte((uint8_t *)a, v);
}

static void wait_ready(void)
{
    while (EECR & _BV(EEWE)) wdt_reset();
}

static uint32_t crc32_ee(uint16_t a, uint16_t n)
{
    uint32_t c = 0xFFFFFFFFUL;
    for (uint16_t i = 0; i < n; i++) {
        c ^= rd(a + i);
        for (uint8_t k = 0; k < 8; k++) c = (c >> 1) ^ (0xEDB88320UL & (uint32_t)(-(int32_t)(c & 1)));
        if ((i & 255) == 0) wdt_reset();
    }
    return ~c;
}

typedef struct {
    uint16_t gen, size;
    uint32_t crc;
} rec_t;

static uint8_t rec_read(uint8_t s, rec_t *r)
{
    uint8_t b[REC_LEN];
    uint16_t c = 0xFFFF;
    for (uint8_t i = 0; i < REC_LEN; i++) b[i] = rd(REC_ADDR(s) + i);
    for (uint8_t i = 0; i < REC_LEN - 2; i++) c = _crc_xmodem_update(c, b[i]);
    if (get16(b) != REC_MAGIC || get16(b + 10) != c) return 0;
    r->gen = get16(b + 2);
    r->size = get16(b + 4);
    r->crc = get32(b + 6);
    return r->size >= MODEL_MIN && r->size <= MODEL_MAX;
}

void model_boot(void)
{
    rec_t r;
    uint16_t best = 0;
    active = -1;
    for (uint8_t s = 0; s < 2; s++) {
        if (!rec_read(s, &r) || crc32_ee(SLOT_ADDR(s), r.size) != r.crc) continue;
        if (active < 0 || r.gen > best) {
            active = (int8_t)s;
            best = r.gen;
        }
    }
}

model_err_t model_begin(uint16_t tag, uint16_t size, uint32_t crc, uint8_t format)
{
    if (format != 1) return (E_BAD_ARGUMENT << 8) | 3;
    if (size < MODEL_MIN || size > MODEL_MAX) return (E_OUT_OF_RANGE << 8) | 1;
    uint8_t spare = active == 0 ? 1 : 0;
    wr(REC_ADDR(spare), 0); /* the spare's record is no longer valid (its magic is broken) */
    wait_ready();
    up.tag = tag;
    up.size = size;
    up.crc = crc;
    up.slot = spare;
    up.open = 1;
    return 0;
}

model_err_t model_chunk(uint16_t tag, uint16_t offset, const uint8_t *data, uint8_t len)
{
    if (!up.open || tag != up.tag) return (E_BAD_ARGUMENT << 8) | 0;
    if (len == 0 || len > MODEL_MAX_CHUNK) return (E_BAD_ARGUMENT << 8) | 2;
    if ((uint32_t)offset + len > up.size) return (E_OUT_OF_RANGE << 8) | 1;
    for (uint8_t i = 0; i < len; i++) wr(SLOT_ADDR(up.slot) + offset + i, data[i]);
    wait_ready(); /* stored before the ACK */
    return 0;
}

/* The header checks of protocol/onboard.py ModelImage. */
static uint8_t header_ok(uint16_t a, uint16_t size)
{
    uint8_t ny = rd(a + 3), np = rd(a + 4);
    int16_t oy = (int16_t)rd16(a + 5), op = (int16_t)rd16(a + 7);
    uint16_t step = rd16(a + 9), scale = rd16(a + 11), far = rd16(a + 13);
    uint16_t cells = (uint16_t)ny * np;
    if (rd16(a) != IMG_MAGIC || rd(a + 2) != 1) return 0;
    if (ny < 2 || np < 2 || ny > 64 || np > 64 || cells > MODEL_MAX - MODEL_HDR || size != MODEL_HDR + cells) return 0;
    if (step < 384 || step > 2560 || oy < -15360 || oy > 0 || op < -15360 || op > 0) return 0;
    if (scale < 1 || scale > 1027 || far > 16368 || rd(a + 15) > 10) return 0;
    return 1;
}

model_err_t model_commit(uint16_t tag)
{
    if (!up.open || tag != up.tag) return (E_BAD_ARGUMENT << 8) | 0;
    uint16_t a = SLOT_ADDR(up.slot);
    if (crc32_ee(a, up.size) != up.crc) return (E_BAD_ARGUMENT << 8) | 1;
    if (!header_ok(a, up.size)) return (E_BAD_ARGUMENT << 8) | 2;
    rec_t r, o;
    uint16_t gen = (active >= 0 && rec_read((uint8_t)active, &o)) ? o.gen : 0;
    r.gen = gen + 1;
    uint8_t b[REC_LEN];
    put16(b, REC_MAGIC);
    put16(b + 2, r.gen);
    put16(b + 4, up.size);
    put32(b + 6, up.crc);
    uint16_t c = 0xFFFF;
    for (uint8_t i = 0; i < REC_LEN - 2; i++) c = _crc_xmodem_update(c, b[i]);
    put16(b + 10, c);
    /* the magic last: until the record is whole and checked, it is not valid, so a reset keeps the old one */
    for (uint8_t i = 2; i < REC_LEN; i++) wr(REC_ADDR(up.slot) + i, b[i]);
    wr(REC_ADDR(up.slot), b[0]);
    wr(REC_ADDR(up.slot) + 1, b[1]);
    wait_ready();
    active = (int8_t)up.slot;
    up.open = 0;
    return 0;
}

void model_info(uint8_t *out)
{
    rec_t r;
    for (uint8_t i = 0; i < 10; i++) out[i] = 0;
    if (active < 0 || !rec_read((uint8_t)active, &r)) return;
    out[0] = 1;
    out[1] = 1;
    put16(out + 2, r.size);
    put32(out + 4, r.crc);
    put16(out + 8, r.gen);
}

uint16_t model_base(uint32_t *crc)
{
    rec_t r;
    if (active < 0 || !rec_read((uint8_t)active, &r)) return 0;
    if (crc) *crc = r.crc;
    return SLOT_ADDR(active);
}
