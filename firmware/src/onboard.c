#include <avr/eeprom.h>
#include <avr/io.h>
#include <avr/pgmspace.h>

#include "onboard.h"
#include "onboard_tables.h"

/* protocol/onboard.py in C, integer for integer. The per-cell work is kept to 16-bit operands and
 * byte-aligned shifts: a product's high word ((a * b) >> 16) costs one multiply, a shift by 14 or 11 of a
 * 32-bit value would be a loop. */
#define RD(a) eeprom_read_byte((const uint8_t *)(a))
#define RD16(a) ((uint16_t)RD(a) | ((uint16_t)RD((a) + 1) << 8))
#define NCELLS (BAYES_N * BAYES_N)
#define VAR_MAX 65535U
#define KNOT_MAX 32767U
#define INLINE static inline __attribute__((always_inline))

static uint16_t bel_none;
/* the last flat node square's value and its (E, var): they depend on the model only */
static uint8_t flat_ok, flat_t;
static uint16_t flat_e, flat_v;

int16_t ob_cand_yaw(uint8_t c) { return (int16_t)pgm_read_word(&OB_CAND_YAW[c]); }
int16_t ob_cand_pitch(uint8_t c) { return (int16_t)pgm_read_word(&OB_CAND_PITCH[c]); }

/* (a * b) >> 16, the high word of the exact product (floor), in four hardware multiplies (AVR201) */
INLINE int16_t mulsu_hi(int16_t a, uint16_t b)
{
    int16_t r;
    uint8_t t, z;
    __asm__("clr %[z]\n\t"
            "mul %A[a], %A[b]\n\t"
            "mov %[t], r1\n\t"
            "mulsu %B[a], %B[b]\n\t"
            "movw %A[r], r0\n\t"
            "mul %A[a], %B[b]\n\t"
            "add %[t], r0\n\t"
            "adc %A[r], r1\n\t"
            "adc %B[r], %[z]\n\t"
            "mulsu %B[a], %A[b]\n\t"
            "sbc %B[r], %[z]\n\t"
            "add %[t], r0\n\t"
            "adc %A[r], r1\n\t"
            "adc %B[r], %[z]\n\t"
            "clr r1"
            : [r] "=&r"(r), [t] "=&r"(t), [z] "=&r"(z)
            : [a] "a"(a), [b] "a"(b)
            : "r0");
    return r;
}

INLINE uint16_t mulu_hi(uint16_t a, uint16_t b)
{
    uint16_t r;
    uint8_t t, z;
    __asm__("clr %[z]\n\t"
            "mul %A[a], %A[b]\n\t"
            "mov %[t], r1\n\t"
            "mul %B[a], %B[b]\n\t"
            "movw %A[r], r0\n\t"
            "mul %A[a], %B[b]\n\t"
            "add %[t], r0\n\t"
            "adc %A[r], r1\n\t"
            "adc %B[r], %[z]\n\t"
            "mul %B[a], %A[b]\n\t"
            "add %[t], r0\n\t"
            "adc %A[r], r1\n\t"
            "adc %B[r], %[z]\n\t"
            "clr r1"
            : [r] "=&r"(r), [t] "=&r"(t), [z] "=&r"(z)
            : [a] "r"(a), [b] "r"(b)
            : "r0");
    return r;
}
/* (d * f) >> 8 (floor) of a signed 16-bit and an 8-bit value, when it fits an i16 */
INLINE int16_t mulsu8_hi(int16_t d, uint8_t f)
{
    int16_t r;
    uint8_t z;
    __asm__("clr %[z]\n\t"
            "mul %A[d], %[f]\n\t"
            "mov %A[r], r1\n\t"
            "mulsu %B[d], %[f]\n\t"
            "mov %B[r], r1\n\t"
            "add %A[r], r0\n\t"
            "adc %B[r], %[z]\n\t"
            "clr r1"
            : [r] "=&r"(r), [z] "=&r"(z)
            : [d] "a"(d), [f] "a"(f)
            : "r0");
    return r;
}

/* a * f of a 16-bit and an 8-bit value (24 bits) */
INLINE __uint24 mulu8(uint16_t a, uint8_t f)
{
    __uint24 r;
    __asm__("mul %A[a], %[f]\n\t"
            "mov %A[r], r0\n\t"
            "mov %B[r], r1\n\t"
            "mul %B[a], %[f]\n\t"
            "clr %C[r]\n\t"
            "add %B[r], r0\n\t"
            "adc %C[r], r1\n\t"
            "clr r1"
            : [r] "=&r"(r)
            : [a] "r"(a), [f] "r"(f)
            : "r0");
    return r;
}

/* (a * f) >> 16 of a 16-bit and an 8-bit value */
INLINE uint8_t mulu8_hi16(uint16_t a, uint8_t f)
{
    uint8_t r, t;
    __asm__("mul %A[a], %[f]\n\t"
            "mov %[t], r1\n\t"
            "mul %B[a], %[f]\n\t"
            "add %[t], r0\n\t"
            "mov %[r], r1\n\t"
            "clr r1\n\t" /* eor leaves the carry */
            "adc %[r], r1"
            : [r] "=&r"(r), [t] "=&r"(t)
            : [a] "r"(a), [f] "r"(f)
            : "r0");
    return r;
}

/* a * b, the full product */
INLINE uint32_t mulu32(uint16_t a, uint16_t b)
{
    uint32_t r;
    uint8_t z;
    __asm__("clr %[z]\n\t"
            "mul %B[a], %B[b]\n\t"
            "movw %C[r], r0\n\t"
            "mul %A[a], %A[b]\n\t"
            "movw %A[r], r0\n\t"
            "mul %B[a], %A[b]\n\t"
            "add %B[r], r0\n\t"
            "adc %C[r], r1\n\t"
            "adc %D[r], %[z]\n\t"
            "mul %A[a], %B[b]\n\t"
            "add %B[r], r0\n\t"
            "adc %C[r], r1\n\t"
            "adc %D[r], %[z]\n\t"
            "clr r1"
            : [r] "=&r"(r), [z] "=&r"(z)
            : [a] "r"(a), [b] "r"(b)
            : "r0");
    return r;
}

/* a * b, signed, the full product (AVR201 muls16x16_32) */
INLINE int32_t muls32(int16_t a, int16_t b)
{
    int32_t r;
    uint8_t z;
    __asm__("clr %[z]\n\t"
            "muls %B[a], %B[b]\n\t"
            "movw %C[r], r0\n\t"
            "mul %A[a], %A[b]\n\t"
            "movw %A[r], r0\n\t"
            "mulsu %B[a], %A[b]\n\t"
            "sbc %D[r], %[z]\n\t"
            "add %B[r], r0\n\t"
            "adc %C[r], r1\n\t"
            "adc %D[r], %[z]\n\t"
            "mulsu %B[b], %A[a]\n\t"
            "sbc %D[r], %[z]\n\t"
            "add %B[r], r0\n\t"
            "adc %C[r], r1\n\t"
            "adc %D[r], %[z]\n\t"
            "clr r1"
            : [r] "=&r"(r), [z] "=&r"(z)
            : [a] "a"(a), [b] "a"(b)
            : "r0");
    return r;
}

/* (a * b) >> 14 of two Q14 values (|a * b| <= 2^29, so the product's << 2 stays in 32 bits) */
INLINE int16_t mul14(int16_t a, int16_t b)
{
    union { uint32_t u; uint16_t w[2]; } p;
    p.u = (uint32_t)muls32(a, b) << 2;
    return (int16_t)p.w[1];
}

/* EEPROM byte without the library's busy wait (LOCATE writes nothing; ob_update/ob_choose wait once) */
INLINE uint8_t ee_rd(uint16_t a)
{
    EEAR = a;
    EECR |= _BV(EERE);
    return EEDR;
}

static void ee_idle(void)
{
    while (EECR & _BV(EEWE)) {}
}

/* the knots at E: x = E in 1/256 of the knot spacing (k = x >> 8, the fraction its low byte) */
INLINE uint16_t var_at(const ob_model_t *m, uint16_t e16)
{
    __uint24 x = m->fr_l ? (__uint24)e16 << m->fr_l : (__uint24)(e16 >> m->fr_r);
    uint16_t k = (uint16_t)(x >> 8);
    if (k >= 16) return m->vt[16];
    return (uint16_t)(m->vt[k] + mulsu8_hi(m->dv[k], (uint8_t)x));
}

static uint16_t clampv(uint16_t v) { return v < 4 ? 4 : v; }

void ob_load(ob_model_t *m, uint16_t a, uint8_t n)
{
    uint8_t ny = RD(a + 3);
    m->np = RD(a + 4);
    m->ny1 = (uint8_t)(ny - 1);
    m->np1 = (uint8_t)(m->np - 1);
    m->inv = (uint16_t)((1UL << 24) / RD16(a + 9));
    m->oyi = (int16_t)(((int32_t)(int16_t)RD16(a + 5) * m->inv) >> 16);
    m->opi = (int16_t)(((int32_t)(int16_t)RD16(a + 7) * m->inv) >> 16);
    m->scale16 = (uint16_t)(RD16(a + 11) << 4);
    m->far = RD16(a + 13);
    uint8_t es = RD(a + 15);
    m->e_shift = es;
    m->fr_l = es <= 8 ? (uint8_t)(8 - es) : 0;
    m->fr_r = es > 8 ? (uint8_t)(es - 8) : 0;
    m->blur = RD16(a + 16);
    for (uint8_t k = 0; k < 17; k++) {
        uint32_t v = (uint32_t)RD16(a + 18 + 2 * k) / n + RD16(a + 52 + 2 * k);
        m->vt[k] = v > KNOT_MAX ? KNOT_MAX : (uint16_t)v;
    }
    for (uint8_t k = 0; k < 16; k++) m->dv[k] = (int16_t)(m->vt[k + 1] - m->vt[k]);
    m->base = a + 86;
    m->far_var = clampv(var_at(m, m->far));
    flat_ok = 0;
}

void ob_reset(void)
{
    for (uint16_t c = 0; c < NCELLS; c++) bel[c] = OB_CELL_PRIOR;
    bel_none = OB_NONE_PRIOR;
}

static int16_t isin(int16_t cdeg)
{
    uint16_t a = (uint16_t)(cdeg < 0 ? -cdeg : cdeg);
    uint8_t k = (uint8_t)(a / 100);
    uint8_t f = (uint8_t)(a - 100 * k);
    int16_t t0 = (int16_t)pgm_read_word(&OB_SIN[k]), t1 = (int16_t)pgm_read_word(&OB_SIN[k + 1]);
    int16_t v = (int16_t)(t0 + (int16_t)(((int32_t)(t1 - t0) * f * 656) >> 16));
    return cdeg < 0 ? (int16_t)-v : v;
}

static int16_t icos(int16_t cdeg) { return isin((int16_t)(9000 - (cdeg < 0 ? -cdeg : cdeg))); }

void ob_pose(ob_pose_t *p, int16_t yaw, int16_t pitch)
{
    int16_t ct = icos(pitch), st = isin(pitch), cy = icos(yaw), sy = isin(yaw);
    for (uint8_t i = 0; i < BAYES_N; i++) {
        int16_t cc = (int16_t)pgm_read_word(&OB_CC[i]), ss = (int16_t)pgm_read_word(&OB_SS[i]);
        union { uint32_t u; uint16_t w[2]; } x;
        x.u = (uint32_t)(muls32(cc, cy) + muls32(ss, sy)) << 2;
        int16_t cd = (int16_t)x.w[1];
        x.u = (uint32_t)(muls32(ss, cy) - muls32(cc, sy)) << 2;
        p->sd[i] = (int16_t)x.w[1];
        p->A[i] = mul14(ct, cd);
        p->B[i] = mul14(st, cd);
        p->C[i] = mul14(st, ss);
        p->D[i] = mul14(ct, ss);
    }
}

/* Expected reading (Q4 counts) and its variance (Q4 counts^2) of the cell in yaw row (A, B, sd) and pitch
 * column (C, D, cb) of the pose. */
INLINE uint16_t expect(const ob_model_t *m, int16_t A, int16_t B, int16_t sd, int16_t C, int16_t D, uint16_t cb,
                       uint16_t *var)
{
    int16_t g = (int16_t)(16384 - (int16_t)(mulsu_hi(A, cb) + C));
    if (g < 0) g = 0;
    uint8_t k = (uint8_t)((uint16_t)g >> 8);
    if (k >= OB_F_N) goto outside;
    {
        uint16_t f0 = pgm_read_word(&OB_F[k]), f1 = pgm_read_word(&OB_F[k + 1]);
        uint16_t f = (uint16_t)(f0 + (uint8_t)(((uint16_t)(uint8_t)(f1 - f0) * (uint8_t)g) >> 8)); /* steps < 256 */
        uint16_t fs = mulu_hi((uint16_t)(f << 1), m->inv); /* (f * inv) >> 15 */
        /* |right|, |up| <= sin 75.5 deg here (k < F_N), so twice them fits an i16 */
        int16_t py = (int16_t)(mulsu_hi((int16_t)(mulsu_hi(sd, cb) << 1), fs) - m->oyi);
        int16_t pp = (int16_t)(mulsu_hi((int16_t)((int16_t)(D - mulsu_hi(B, cb)) << 1), fs) - m->opi);
        if (py < 0 || pp < 0) goto outside;
        uint8_t iy = (uint8_t)((uint16_t)py >> 8), ip = (uint8_t)((uint16_t)pp >> 8);
        if (iy >= m->ny1 || ip >= m->np1) goto outside;
        uint8_t fy = (uint8_t)py, fp = (uint8_t)pp;
        uint16_t a0 = (uint16_t)(m->base + (uint16_t)(iy * m->np) + ip);
        uint8_t t00 = ee_rd(a0), t01 = ee_rd(a0 + 1);
        a0 += m->np;
        uint8_t t10 = ee_rd(a0), t11 = ee_rd(a0 + 1);
        uint16_t e16, v;
        if (t00 == t01 && t00 == t10 && t00 == t11) {
            /* a flat square: E is the node's, no gradient */
            if (flat_ok && flat_t == t00) {
                *var = flat_v;
                return flat_e;
            }
            e16 = mulu_hi((uint16_t)(t00 << 8), m->scale16);
            v = clampv(var_at(m, e16));
            flat_ok = 1;
            flat_t = t00;
            flat_e = e16;
            flat_v = v;
        } else {
            /* t00 * 256 + (t10 - t00) * fy in [0, 65280], from 8 x 8 products (mod 2^16) */
            uint16_t a = (uint16_t)((uint16_t)(t00 << 8) - (uint16_t)t00 * fy + (uint16_t)t10 * fy);
            uint16_t b = (uint16_t)((uint16_t)(t01 << 8) - (uint16_t)t01 * fy + (uint16_t)t11 * fy);
            /* e = a + ((b - a) * fp >> 8) = (a * (256 - fp) + b * fp) >> 8, all of it >= 0 */
            __uint24 ee = ((__uint24)a << 8) - mulu8(a, fp) + mulu8(b, fp);
            uint16_t e = (uint16_t)(ee >> 8);
            e16 = mulu_hi(e, m->scale16);
            int16_t gy = (int16_t)(t10 - t00 + t11 - t01), gp = (int16_t)(t01 - t00 + t11 - t10);
            uint16_t ay = (uint16_t)(gy < 0 ? -gy : gy), ap = (uint16_t)(gp < 0 ? -gp : gp);
            uint16_t g2 = 65535U;
            if (ay < 256 && ap < 256) {
                uint16_t s1 = (uint16_t)((uint8_t)ay * (uint8_t)ay), s2 = (uint16_t)((uint8_t)ap * (uint8_t)ap);
                g2 = (uint16_t)(s1 + s2);
                if (g2 < s1) g2 = 65535U;
            }
            uint16_t v0 = var_at(m, e16);
            v = (uint16_t)(v0 + mulu_hi(g2, m->blur));
            if (v < v0) v = VAR_MAX;
            v = clampv(v);
        }
        *var = v;
        return e16;
    }
outside:
    *var = m->far_var;
    return m->far;
}

INLINE uint16_t likelihood_in(uint16_t b16, uint16_t e16, uint16_t var)
{
    /* variance bin: 8 per octave, vi = (msb - 2) * 8 + the 3 bits after the leading one (var >= 4) */
    uint8_t msb = 15;
    uint16_t x = var;
    if (x < 256) {
        x <<= 8;
        msb = 7;
    }
    if (x < 0x1000U) { x <<= 4; msb -= 4; }
    if (x < 0x4000U) { x <<= 2; msb -= 2; }
    if (x < 0x8000U) { x <<= 1; msb -= 1; }
    uint8_t vi = (uint8_t)((uint8_t)(msb - 2) * 8 + ((uint8_t)(x >> 12) & 7));
    uint16_t d = b16 > e16 ? b16 - e16 : e16 - b16;
    uint32_t z32 = mulu32(d, pgm_read_word(&OB_RZ[vi])); /* z = z32 >> 11: Q8 of |B - E| / sqrt(2 var) */
    if (z32 >= (4096UL << 11)) return 1;
    uint16_t zz = (uint16_t)(z32 >> 8) >> 3;
    uint8_t k = (uint8_t)(zz >> 4);
    uint16_t t0 = pgm_read_word(&OB_TT[k]), t1 = pgm_read_word(&OB_TT[k + 1]);
    uint16_t lt = (uint16_t)(t0 - (uint16_t)(((uint16_t)(t0 - t1) * (uint8_t)(zz & 15)) >> 4));
    uint16_t l = mulu_hi(lt, pgm_read_word(&OB_NORM[vi]));
    return l ? l : 1;
}

static uint16_t likelihood(uint16_t b16, uint16_t e16, uint16_t var) { return likelihood_in(b16, e16, var); }

/* q * 2^-t (t > 0) or q * 2^u, for q <= the peak product: the peak lands in [2^15, 2^16) */
static uint16_t rescale(uint32_t q, uint8_t t, uint8_t u)
{
    if (t) return (uint16_t)(q >> t);
    return (uint16_t)((uint16_t)q << u);
}

void ob_update(const ob_model_t *m, const ob_pose_t *p, uint16_t b16)
{
    ee_idle();
    uint16_t lfar = likelihood(b16, m->far, m->far_var);
    uint32_t pmax = (uint32_t)bel_none * lfar; /* only its bit length matters: the OR of the products */
    uint16_t me = m->far, mv = m->far_var, ml = lfar; /* the last (E, var) and its likelihood */
    uint16_t *bp = bel, *lp = lik;
    for (uint8_t i = 0; i < BAYES_N; i++) {
        int16_t A = p->A[i], B = p->B[i], sd = p->sd[i];
        for (uint8_t j = 0; j < BAYES_N; j++) {
            uint16_t v;
            uint16_t e = expect(m, A, B, sd, p->C[j], p->D[j], pgm_read_word(&OB_CQ[j]), &v);
            if (e != me || v != mv) {
                me = e;
                mv = v;
                ml = likelihood_in(b16, e, v);
            }
            /* the product, whole: its high word in bel[], its low word in lik[] */
            union { uint32_t u; uint16_t w[2]; } q;
            q.u = mulu32(*bp, ml);
            *bp++ = q.w[1];
            *lp++ = q.w[0];
            pmax |= q.u;
        }
    }
    uint8_t t = 0, u = 0;
    uint32_t qm = pmax;
    while (qm >= 65536UL) { qm >>= 1; t++; }
    while (qm < 32768UL) { qm <<= 1; u++; }
    bp = bel;
    lp = lik;
    uint16_t *end = bel + NCELLS;
    if (t >= 16) { /* the usual case: the high word, shifted by at most a few bits */
        uint8_t s = (uint8_t)(t - 16);
        do {
            uint16_t v = *bp >> s;
            *bp++ = v ? v : 1;
        } while (bp != end);
    } else if (t >= 9) { /* q >> t = bits 16..31 of q * 2^(16 - t) (q < 2^(16 + t), so they are all of it) */
        uint8_t mul = (uint8_t)(1U << (16 - t));
        do {
            uint16_t lo = *lp++;
            uint16_t v = (uint16_t)(*bp * mul + mulu8_hi16(lo, mul));
            *bp++ = v ? v : 1;
        } while (bp != end);
    } else if (t) {
        uint16_t mul = (uint16_t)(1U << (16 - t));
        do {
            uint16_t v = (uint16_t)(*bp * mul + mulu_hi(*lp++, mul));
            *bp++ = v ? v : 1;
        } while (bp != end);
    } else { /* the peak below 2^15: all of it in the low word */
        do {
            uint16_t v = (uint16_t)(*lp++ << u);
            *bp++ = v ? v : 1;
        } while (bp != end);
    }
    uint16_t v = rescale((uint32_t)bel_none * lfar, t, u);
    bel_none = v ? v : 1;
}

void ob_summary(ob_summary_t *s)
{
    uint32_t sum = bel_none;
    uint16_t best = 0, bc = 0;
    for (uint16_t c = 0; c < NCELLS; c++) {
        sum += bel[c];
        if (bel[c] > best) { best = bel[c]; bc = c; }
    }
    s->peak_i = (uint8_t)(bc / BAYES_N);
    s->peak_j = (uint8_t)(bc % BAYES_N);
    uint32_t q = ((uint32_t)best << 16) / sum;
    s->peak_q16 = q > 65535UL ? 65535U : (uint16_t)q;
    q = ((uint32_t)bel_none << 16) / sum;
    s->none_q16 = q > 65535UL ? 65535U : (uint16_t)q;
}

uint8_t ob_choose(const ob_model_t *m, ob_pose_t *ps, float *score, uint8_t (*poll)(void))
{
    /* the cells: live (within 2^-10 of the largest), every m-th in row-major order; lik[] is free now:
     * lik[0..K) their (i << 8 | j), lik[K..2K) their weights */
    uint16_t mx = 0, live = 0;
    for (uint16_t c = 0; c < NCELLS; c++) if (bel[c] > mx) mx = bel[c];
    uint16_t thr = mx >> 10;
    if (thr < 1) thr = 1;
    for (uint16_t c = 0; c < NCELLS; c++) live += bel[c] >= thr;
    uint16_t step = (uint16_t)((live + OB_K_CELLS - 1) / OB_K_CELLS);
    uint32_t total = bel_none;
    uint16_t np = 0, left = 0;
    uint16_t *bp = bel;
    for (uint8_t i = 0; i < BAYES_N; i++) {
        for (uint8_t j = 0; j < BAYES_N; j++) {
            uint16_t b = *bp++;
            if (b < thr) continue;
            if (left == 0) { /* every step-th live cell, the first one included */
                lik[OB_K_CELLS + np] = b;
                lik[np++] = (uint16_t)((uint16_t)i << 8 | j);
                total += (uint32_t)b * step;
                left = step;
            }
            left--;
        }
    }
    uint8_t sh = 0;
    while ((total >> sh) > 65535UL) sh++;
    uint16_t nk = 0;
    for (uint16_t k = 0; k < np; k++) {
        uint16_t w = (uint16_t)(((uint32_t)lik[OB_K_CELLS + k] * step) >> sh);
        if (w) {
            lik[nk] = lik[k];
            lik[OB_K_CELLS + nk] = w;
            nk++;
        }
    }
    uint16_t wn = (uint16_t)(bel_none >> sh);
    uint8_t best = 0;
    float bs = -1.0f;
    ee_idle();
    for (uint8_t cand = 0; cand < OB_N_CAND; cand++) {
        if (poll && poll()) return 0xFF;
        ob_pose(ps, ob_cand_yaw(cand), ob_cand_pitch(cand));
        uint32_t s0 = wn, s1 = (uint32_t)wn * m->far, sv = (uint32_t)wn * m->far_var;
        uint32_t hi = 0, lo = 0; /* sum of w * e^2 besides "none"'s = hi * 2^16 + lo */
        for (uint16_t k = 0; k < nk; k++) {
            uint16_t c = lik[k], w = lik[OB_K_CELLS + k];
            uint8_t i = (uint8_t)(c >> 8), j = (uint8_t)c;
            uint16_t v;
            uint16_t e = expect(m, ps->A[i], ps->B[i], ps->sd[i], ps->C[j], ps->D[j], pgm_read_word(&OB_CQ[j]), &v);
            union { uint32_t u; uint16_t w[2]; } we;
            we.u = (uint32_t)w * e;
            s0 += w;
            s1 += we.u;
            uint32_t l = (uint32_t)we.w[0] * e;
            lo += l;
            if (lo < l) hi += 65536UL;
            hi += (uint32_t)we.w[1] * e;
            sv += (uint32_t)w * v;
        }
        uint64_t sq = ((uint64_t)hi << 16) + lo + (uint64_t)((uint32_t)wn * m->far) * m->far;
        uint64_t vv = (uint64_t)s0 * sq - (uint64_t)s1 * s1;
        uint64_t dd = (uint64_t)s0 * sv;
        float sc = (float)vv / (float)dd;
        if (sc > bs) {
            bs = sc;
            best = cand;
        }
    }
    *score = bs;
    return best;
}
