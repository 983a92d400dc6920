#include <avr/pgmspace.h>
#include <string.h>

#include "bayes.h"
#include "link.h"

/* round(65535 * exp(-k / 16)), k = 0..256 */
static const uint16_t EXP_Q16[257] PROGMEM = {
    65535, 61564, 57834, 54330, 51039, 47946, 45042, 42313, 39749, 37341, 35078, 32953,
    30957, 29081, 27319, 25664, 24109, 22648, 21276, 19987, 18776, 17639, 16570, 15566,
    14623, 13737, 12905, 12123, 11388, 10698, 10050, 9441, 8869, 8332, 7827, 7353,
    6907, 6489, 6096, 5726, 5379, 5054, 4747, 4460, 4190, 3936, 3697, 3473,
    3263, 3065, 2879, 2705, 2541, 2387, 2242, 2107, 1979, 1859, 1746, 1641,
    1541, 1448, 1360, 1278, 1200, 1128, 1059, 995, 935, 878, 825, 775,
    728, 684, 642, 604, 567, 533, 500, 470, 442, 415, 390, 366,
    344, 323, 303, 285, 268, 252, 236, 222, 209, 196, 184, 173,
    162, 153, 143, 135, 127, 119, 112, 105, 99, 93, 87, 82,
    77, 72, 68, 64, 60, 56, 53, 50, 47, 44, 41, 39,
    36, 34, 32, 30, 28, 27, 25, 23, 22, 21, 19, 18,
    17, 16, 15, 14, 13, 13, 12, 11, 10, 10, 9, 9,
    8, 8, 7, 7, 6, 6, 6, 5, 5, 5, 4, 4,
    4, 4, 3, 3, 3, 3, 3, 2, 2, 2, 2, 2,
    2, 2, 2, 1, 1, 1, 1, 1, 1, 1, 1, 1,
    1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0,
    0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
    0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
    0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
    0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
    0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
    0, 0, 0, 0, 0,};

uint16_t bel[BAYES_N * BAYES_N];         /* belief, scaled so the peak is in [2^15, 2^16); never 0 */
uint16_t lik[BAYES_N * BAYES_N];         /* the last update's likelihoods, Q0.16 */
static uint16_t n_updates;

#define VAR_MIN_Q8 256UL      /* 1 count^2 */
#define VAR_MAX_Q8 8000000UL  /* keeps 512 * var in 32 bits */

static struct {
    uint16_t wy, wp;       /* widths, cdeg: r^2 = (dyaw/wy)^2 + (dpitch/wp)^2 */
    uint32_t ky, kp;       /* floor(2^28 / w) */
    uint16_t var0_q8;      /* noise variance at zero signal, counts^2, Q8.8 */
    uint16_t var1_q8;      /* variance per count of reading, Q8.8 */
    uint16_t t_q4[BAYES_TABLE]; /* expected counts x 16 at r^2 = k / 8 */
} m;

static void default_model(void)
{
    /* the paper's parabola with the ideal preset: 12 % of full scale on axis, 0 at 45 / 36 degrees */
    m.wy = 4500;
    m.wp = 3600;
    m.ky = (1UL << 28) / m.wy;
    m.kp = (1UL << 28) / m.wp;
    m.var0_q8 = 576; /* 1.5^2 */
    m.var1_q8 = 5;   /* 0.02 */
    for (uint8_t k = 0; k < BAYES_TABLE; k++) m.t_q4[k] = k <= 8 ? (uint16_t)((1964U * (8U - k)) / 8U) : 0;
}

void bayes_reset(void)
{
    static uint8_t have_model;
    if (!have_model) {
        default_model();
        have_model = 1;
    }
    for (uint16_t c = 0; c < BAYES_N * BAYES_N; c++) bel[c] = 65535;
    n_updates = 0;
}

int8_t bayes_set_model(const uint8_t *b)
{
    uint16_t wy = get16(b), wp = get16(b + 2);
    if (wy < BAYES_WIDTH_MIN) return 0;
    if (wp < BAYES_WIDTH_MIN) return 1;
    m.wy = wy;
    m.wp = wp;
    m.ky = (1UL << 28) / wy;
    m.kp = (1UL << 28) / wp;
    m.var0_q8 = get16(b + 4);
    m.var1_q8 = get16(b + 6);
    for (uint8_t k = 0; k < BAYES_TABLE; k++) {
        uint16_t t = get16(b + 8 + 2 * k);
        if (t > 1023U * 16U) return (int8_t)(4 + k);
        m.t_q4[k] = t;
    }
    return -1;
}

/* (|d| * 4096 / w)^2 >> 12 with the division done as a multiplication by k = floor(2^28 / w):
 * q = min((|d| * k) >> 16, 8192), r^2 contribution = min(q^2 >> 12, 8192), Q12. */
static uint16_t axis_r2(int32_t d, uint32_t k)
{
    if (d < 0) d = -d;
    uint32_t q = ((uint32_t)d * k) >> 16;
    if (q > 8192) q = 8192;
    uint32_t u = (q * q) >> 12;
    return u > 8192 ? 8192 : (uint16_t)u;
}

static uint16_t isqrt32(uint32_t v)
{
    uint32_t r = 0, bit = 1UL << 30;
    while (bit > v) bit >>= 2;
    while (bit) {
        if (v >= r + bit) {
            v -= r + bit;
            r = (r >> 1) + bit;
        } else {
            r >>= 1;
        }
        bit >>= 2;
    }
    return (uint16_t)r;
}

static int16_t g_b16;
static uint16_t g_recip;

/* Likelihood (Q0.16) of this update's reading at a cell of elliptical radius^2 r2 (Q12). */
static inline __attribute__((always_inline)) uint16_t likelihood(uint16_t r2)
{
    if (r2 > 8192) r2 = 8192;
    uint8_t seg = (uint8_t)(r2 >> 9);
    int16_t e;
    if (seg >= 16) e = (int16_t)m.t_q4[16];
    else {
        int16_t t0 = (int16_t)m.t_q4[seg], t1 = (int16_t)m.t_q4[seg + 1];
        e = (int16_t)(t0 + (int16_t)(((int32_t)(int16_t)(t1 - t0) * (int16_t)(r2 & 511)) >> 9));
    }
    int16_t d = (int16_t)(g_b16 - e);
    uint16_t ad = (uint16_t)(d < 0 ? -d : d);
    uint32_t z = ((uint32_t)ad * g_recip) >> 8; /* |B - E| / sqrt(2 var), Q12 */
    if (z >= 16384UL) return 0;
    uint16_t z16 = (uint16_t)z;
    uint16_t x = (uint16_t)(((uint32_t)z16 * z16) >> 16); /* (B - E)^2 / (2 var), Q8, < 4096 */
    uint8_t kk = (uint8_t)(x >> 4);
    uint16_t a = pgm_read_word(&EXP_Q16[kk]), bb = pgm_read_word(&EXP_Q16[kk + 1]);
    return (uint16_t)(a - (uint16_t)(((uint16_t)(a - bb) * (uint8_t)(x & 15)) >> 4));
}

void bayes_update(int16_t h, int16_t k, uint16_t counts, bayes_result_t *r)
{
    uint16_t U[BAYES_N], V[BAYES_N];
    for (uint8_t i = 0; i < BAYES_N; i++) {
        int32_t centre = ((int32_t)i - 12) * BAYES_CELL_CDEG;
        U[i] = axis_r2(centre - h, m.ky);
        V[i] = axis_r2(centre - k, m.kp);
    }
    /* noise variance at this reading, counts^2 Q8.8, floored at 1 count^2 */
    uint32_t var = (uint32_t)m.var0_q8 + (uint32_t)m.var1_q8 * counts;
    if (var < VAR_MIN_Q8) var = VAR_MIN_Q8;
    if (var > VAR_MAX_Q8) var = VAR_MAX_Q8;
    uint16_t s_q8 = isqrt32(var * 512UL);              /* sqrt(2 var), Q8 */
    uint16_t recip = (uint16_t)((1UL << 24) / s_q8);   /* 2^16 / sqrt(2 var) */
    int16_t b16 = (int16_t)(counts * 16);

    /* pass 1: likelihoods exp(-(B - E)^2 / (2 var)) per cell, and the largest product Bel * L */
    g_b16 = b16;
    g_recip = recip;
    uint16_t *lp = lik;
    const uint16_t *bp = bel;
    uint32_t pmax = 0;
    for (uint8_t i = 0; i < BAYES_N; i++) {
        uint16_t ui = U[i];
        const uint16_t *vp = V;
        for (uint8_t j = 0; j < BAYES_N; j++) {
            uint16_t L = likelihood(ui + *vp++);
            *lp++ = L;
            uint32_t p = (uint32_t)*bp++ * L;
            if (p > pmax) pmax = p;
        }
    }
    /* pass 2: Bel' = Bel * L scaled by a power of two so the peak lands in [2^15, 2^16); never 0.
     * P >> t is taken as the high word of P << (16 - t), which cannot overflow since P < 2^(16 + t). */
    r->status = 0;
    uint32_t sum = 0;
    uint16_t best = 0, bc = 0;
    uint16_t c;
    if (pmax == 0) {
        r->status = 1; /* the reading is impossible everywhere: keep the prior */
        for (c = 0; c < BAYES_N * BAYES_N; c++) {
            uint16_t v = bel[c];
            sum += v;
            if (v > best) { best = v; bc = c; }
        }
    } else {
        uint8_t t = 0, u = 0;
        uint32_t qm = pmax;
        while (qm >= 65536UL) { qm >>= 1; t++; }
        while (qm < 32768UL) { qm <<= 1; u++; }
        uint8_t sh = t ? (uint8_t)(16 - t) : (uint8_t)(16 + u); /* left shift, then take the high word */
        for (c = 0; c < BAYES_N * BAYES_N; c++) {
            uint32_t p = (uint32_t)bel[c] * lik[c];
            uint16_t v = sh >= 16 ? (uint16_t)(p << (sh - 16)) : (uint16_t)((p << sh) >> 16);
            if (v == 0) v = 1;
            bel[c] = v;
            sum += v;
            if (v > best) { best = v; bc = c; }
        }
        n_updates++;
    }
    r->peak_i = (uint8_t)(bc / BAYES_N);
    r->peak_j = (uint8_t)(bc % BAYES_N);
    uint32_t pq = ((uint32_t)best << 16) / sum;
    r->peak_q16 = pq > 65535UL ? 65535U : (uint16_t)pq;
    r->updates = n_updates;
}

void bayes_get_row(uint8_t i, uint8_t *out)
{
    for (uint8_t j = 0; j < BAYES_N; j++) put16(out + 2 * j, bel[i * BAYES_N + j]);
}
