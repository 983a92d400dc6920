/* UART0 link: interrupt-driven receive ring, COBS framing, CRC-16/CCITT-FALSE, link counters. */
#ifndef SERES_LINK_H
#define SERES_LINK_H
#include <stdint.h>

#define HDR_SIZE 4
#define CRC_SIZE 2
#define MAX_BODY 64
#define MAX_RAW (HDR_SIZE + MAX_BODY + CRC_SIZE)   /* 70 */
#define MAX_ENCODED (MAX_RAW + MAX_RAW / 254 + 1)  /* 71 */

typedef struct {
    uint32_t frames_rx, frames_tx, crc_errors, framing_errors, overruns, unknown_types;
} link_counters_t;

extern link_counters_t g_link;

void link_init(void);
/* Poll the receive ring. Returns the length of a good (COBS ok, CRC ok) decoded frame placed in
 * `raw` (header ‖ body ‖ crc), or 0 when no complete frame is available yet. Bad frames are counted
 * and dropped here. Never blocks. */
uint8_t link_poll(uint8_t *raw);
/* Build header ‖ body ‖ crc into `raw` (MAX_RAW bytes) and return its length. */
uint8_t link_build(uint8_t *raw, uint8_t type, uint16_t seq, const uint8_t *body, uint8_t len);
/* COBS-encode and transmit a raw frame (blocking on the UART), delimiter included. */
void link_send_raw(const uint8_t *raw, uint8_t len);
/* True when received bytes wait in the ring (cheap; safe with interrupts off). */
uint8_t link_rx_pending(void);
/* Copy of the overrun counter (written by the RX ISR). */
uint32_t link_overruns(void);

/* little-endian helpers */
static inline void put16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static inline void put32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); p[2] = (uint8_t)(v >> 16); p[3] = (uint8_t)(v >> 24);
}
static inline uint16_t get16(const uint8_t *p) { return (uint16_t)p[0] | ((uint16_t)p[1] << 8); }
static inline uint32_t get32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

#endif
