/* LOCATE's fixed-point algorithm (SPEC 9.2), the integer operations of protocol/onboard.py, on the 24 x 24
 * Bayes grid (bayes.c's memory) plus a "no beacon" state, with the model image in EEPROM (model.c). */
#ifndef SERES_ONBOARD_H
#define SERES_ONBOARD_H
#include <stdint.h>

#include "bayes.h"

/* The image's header, turned at LOCATE's start into what the per-cell loop needs (ob_load). */
typedef struct {
    uint16_t base;               /* EEPROM address of the table */
    uint8_t np, ny1, np1;        /* n_pitch, n_yaw - 1, n_pitch - 1 */
    uint8_t e_shift, fr_l, fr_r; /* knot spacing 2^e_shift; its 8-bit fraction: << fr_l or >> fr_r */
    int16_t oyi, opi;            /* the table's origin in Q8 table steps (floor(org_q8 * inv / 2^16)) */
    uint16_t scale16;            /* scale_q8 << 4: e16 = e * scale16 >> 16 */
    uint16_t far, blur;
    uint16_t inv;                /* 2^24 / step_q8 (<= 43690) */
    uint16_t far_var;            /* Q4 counts^2 */
    uint16_t vt[17];             /* variance knots of an n-sample mean, Q4 counts^2, <= 32767 */
    int16_t dv[16];              /* vt[k + 1] - vt[k] */
} ob_model_t;

typedef struct {
    int16_t sd[BAYES_N], A[BAYES_N], B[BAYES_N], C[BAYES_N], D[BAYES_N];
} ob_pose_t;

typedef struct {
    uint8_t peak_i, peak_j;
    uint16_t peak_q16, none_q16;
} ob_summary_t;

void ob_load(ob_model_t *m, uint16_t image_addr, uint8_t samples);
void ob_reset(void);                                       /* uniform prior, P(none) 0.1 */
void ob_pose(ob_pose_t *p, int16_t yaw_cdeg, int16_t pitch_cdeg);
void ob_update(const ob_model_t *m, const ob_pose_t *p, uint16_t b16);
void ob_summary(ob_summary_t *s);
/* The next candidate (index into OB_CAND_*), its score; `poll` is called once per candidate and stops the
 * choice (returning 0xFF) when it returns non-zero. */
uint8_t ob_choose(const ob_model_t *m, ob_pose_t *scratch, float *score, uint8_t (*poll)(void));
int16_t ob_cand_yaw(uint8_t c);
int16_t ob_cand_pitch(uint8_t c);

#endif
