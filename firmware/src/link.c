#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/wdt.h>
#include <util/atomic.h>
#include <util/crc16.h>

#include "config.h"
#include "link.h"

link_counters_t g_link;

/* Receive ring: 256 bytes with 8-bit indices, so the main loop reads `rx_head` (one byte, written only
 * by the ISR) without disabling interrupts. One slot stays free to tell full from empty. */
static volatile uint8_t rx_ring[256];
static volatile uint8_t rx_head; /* written by the ISR */
static volatile uint8_t rx_tail; /* written by the main loop */
static volatile uint32_t rx_overruns;

/* frame assembler */
static uint8_t acc[MAX_ENCODED];
static uint8_t acc_len;
static uint8_t acc_overflow;

ISR(USART0_RX_vect)
{
    uint8_t status = UCSR0A;
    uint8_t b = UDR0;
    uint8_t head = rx_head;
    uint8_t next = (uint8_t)(head + 1);
    if (status & _BV(DOR0)) rx_overruns++; /* the hardware lost a byte before this one */
    if (next == rx_tail) {                 /* ring full: this byte is lost */
        rx_overruns++;
        return;
    }
    rx_ring[head] = b;
    rx_head = next;
}

void link_init(void)
{
    /* U2X must be set before UBRR is written (the baud rate is derived when UBRR is written). */
    UCSR0A = _BV(U2X0);
    UBRR0H = (uint8_t)(UART_UBRR >> 8);
    UBRR0L = (uint8_t)UART_UBRR;
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00); /* 8N1 */
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

uint8_t link_rx_pending(void) { return rx_head != rx_tail; }

uint32_t link_overruns(void)
{
    uint32_t v;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { v = rx_overruns; }
    return v;
}

static uint16_t crc16(const uint8_t *p, uint8_t n)
{
    uint16_t crc = 0xFFFF;
    while (n--) crc = _crc_xmodem_update(crc, *p++);
    return crc;
}

/* In-place COBS decode of acc[0..len). Returns decoded length, or -1 on a malformed run. */
static int16_t cobs_decode(uint8_t *buf, uint8_t len, uint8_t *out)
{
    uint8_t i = 0, o = 0;
    while (i < len) {
        uint8_t code = buf[i++];
        if (code == 0) return -1;
        uint8_t n = (uint8_t)(code - 1);
        if ((uint16_t)i + n > len) return -1;
        while (n--) {
            uint8_t b = buf[i++];
            if (b == 0) return -1;
            out[o++] = b;
        }
        if (code != 0xFF && i < len) out[o++] = 0;
    }
    return o;
}

uint8_t link_poll(uint8_t *raw)
{
    while (rx_tail != rx_head) { /* one-byte index: no cli needed */
        uint8_t t = rx_tail;
        uint8_t b = rx_ring[t];
        rx_tail = (uint8_t)(t + 1);
        if (b != 0) {
            if (acc_overflow) continue;
            if (acc_len >= MAX_ENCODED) { /* > 71 bytes without a delimiter */
                acc_overflow = 1;
                acc_len = 0;
                g_link.framing_errors++;
                continue;
            }
            acc[acc_len++] = b;
            continue;
        }
        /* delimiter */
        if (acc_overflow) {
            acc_overflow = 0;
            continue;
        }
        uint8_t len = acc_len;
        acc_len = 0;
        if (len == 0) continue; /* empty run: ignored silently */
        int16_t n = cobs_decode(acc, len, raw);
        if (n < 0 || n < HDR_SIZE + CRC_SIZE || n > MAX_RAW) {
            g_link.framing_errors++;
            continue;
        }
        uint16_t want = get16(raw + n - CRC_SIZE);
        if (crc16(raw, (uint8_t)(n - CRC_SIZE)) != want) {
            g_link.crc_errors++;
            continue;
        }
        g_link.frames_rx++;
        return (uint8_t)n;
    }
    return 0;
}

uint8_t link_build(uint8_t *raw, uint8_t type, uint16_t seq, const uint8_t *body, uint8_t len)
{
    raw[0] = PROTOCOL_VERSION;
    raw[1] = type;
    put16(raw + 2, seq);
    for (uint8_t i = 0; i < len; i++) raw[HDR_SIZE + i] = body[i];
    uint8_t n = (uint8_t)(HDR_SIZE + len);
    put16(raw + n, crc16(raw, n));
    return (uint8_t)(n + CRC_SIZE);
}

static void tx_byte(uint8_t b)
{
    while (!(UCSR0A & _BV(UDRE0))) wdt_reset();
    UDR0 = b;
}

void link_send_raw(const uint8_t *raw, uint8_t len)
{
    /* streaming COBS: for each block, find the distance to the next zero (or 254 bytes) */
    uint8_t i = 0;
    for (;;) {
        uint8_t run = 0;
        while ((uint8_t)(i + run) < len && raw[i + run] != 0 && run < 254) run++;
        tx_byte((uint8_t)(run + 1));
        for (uint8_t k = 0; k < run; k++) tx_byte(raw[i + k]);
        i = (uint8_t)(i + run);
        if (i >= len) {
            break;
        }
        if (run < 254) {
            i++; /* skip the zero the code byte stands for */
            if (i >= len) { /* frame ends in a zero: one more empty block */
                tx_byte(1);
                break;
            }
        }
    }
    tx_byte(0);
    g_link.frames_tx++;
}
