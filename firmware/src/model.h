/* The on-board sensor model in EEPROM (SPEC 9.1): two slots, each with a directory record; an upload writes
 * the spare slot, the commit checks the image's CRC-32 and header, then writes the spare's record with the
 * next generation. A torn upload leaves the model in force. */
#ifndef SERES_MODEL_H
#define SERES_MODEL_H
#include <stdint.h>

#define MODEL_MAX 1900       /* bytes per slot */
#define MODEL_HDR 86         /* image header (protocol/onboard.py HEADER) */
#define MODEL_MIN (MODEL_HDR + 4)
#define MODEL_MAX_CHUNK 60

/* Result of a request: 0 = ok, else (error code << 8) | detail. */
typedef uint16_t model_err_t;

void model_boot(void);                        /* pick the slot in force (CRC-checked) */
model_err_t model_begin(uint16_t tag, uint16_t size, uint32_t crc, uint8_t format);
model_err_t model_chunk(uint16_t tag, uint16_t offset, const uint8_t *data, uint8_t len);
model_err_t model_commit(uint16_t tag);
/* MODEL_INFO body (10 bytes) of the model in force. */
void model_info(uint8_t *out);
/* EEPROM address of the image in force, 0 if none; its CRC-32 in *crc. */
uint16_t model_base(uint32_t *crc);

#endif
