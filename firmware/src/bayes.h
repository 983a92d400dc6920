/* 24 x 24 Bayes grid update in fixed point (Payne et al., section 3.1): Bel'(s) = eta P(B|s) Bel(s).
 * The exact integer algorithm is specified in firmware/README.md ("Optional messages") and mirrored
 * bit for bit by seres_hil.sim.bayes_fixed_reference. */
#ifndef SERES_BAYES_H
#define SERES_BAYES_H
#include <stdint.h>

#define BAYES_N 24
#define BAYES_CELL_CDEG 420
#define BAYES_TABLE 17
#define BAYES_WIDTH_MIN 1000 /* cdeg: keeps |d| * floor(2^28 / w) in 32 bits */
#define BAYES_MODEL_LEN (8 + 2 * BAYES_TABLE) /* 42 */

typedef struct {
    uint8_t peak_i, peak_j; /* most probable cell (i_yaw, i_pitch) */
    uint16_t peak_q16;      /* its posterior probability, Q0.16 */
    uint16_t updates;       /* updates since the last reset */
    uint8_t status;         /* 0 ok; 1 the reading is impossible everywhere: belief left unchanged */
} bayes_result_t;

/* the grid (also LOCATE's belief, onboard.c) and the likelihood scratch (LOCATE's too) */
extern uint16_t bel[BAYES_N * BAYES_N];
extern uint16_t lik[BAYES_N * BAYES_N];

void bayes_reset(void); /* uniform prior */
/* Model body (BAYES_MODEL). Returns -1 when accepted, else the offending field index. */
int8_t bayes_set_model(const uint8_t *body);
void bayes_update(int16_t yaw_cdeg, int16_t pitch_cdeg, uint16_t counts, bayes_result_t *r);
void bayes_get_row(uint8_t i, uint8_t *out); /* 24 x u16 little-endian, j = 0..23 */

#endif
