#include <avr/eeprom.h>
#include <avr/pgmspace.h>

#include "onboard.h"
#include "onboard_tables.h"

#define RD(a) eeprom_read_byte((const uint8_t *)(a))
#define RD16(a) ((uint16_t)RD(a) | ((uint16_t)RD((a) + 1) << 8))
#define NCELLS (BAYES_N * BAYES_N)
#define VAR_MAX ((1UL << 20) - 1)

static uint16_t bel_none;

int16_t ob_cand_yaw(uint8_t c) { return (int16_t)pgm_read_word(&OB_CAND_YAW[c]); }
int16_t ob_cand_pitch(uint8_t c) { return (int16_t)pgm_read_word(&OB_CAND_PITCH[c]); }

static uint32_t var_at(const ob_model_t *m, uint16_t e16)
{
    uint16_t k = e16 >> m->e_shift;
    if (k >= 16) return m->vt[16];
    int32_t d = (int32_t)m->vt[k + 1] - (int32_t)m->vt[k];
    return (uint32_t)((int32_t)m->vt[k] + ((d * (int32_t)(e16 & ((1U << m->e_shift) - 1))) >> m->e_shift));
}

static uint32_t clampv(uint32_t v) { return v < 4 ? 4 : v > VAR_MAX ? VAR_MAX : v; }

void ob_load(ob_model_t *m, uint16_t a, uint8_t n)
{
    m->ny = RD(a + 3);
    m->np = RD(a + 4);
    m->org_y = (int16_t)RD16(a + 5);
    m->org_p = (int16_t)RD16(a + 7);
    m->inv = (uint16_t)((1UL << 24) / RD16(a + 9));
    m->scale = RD16(a + 11);
    m->far = RD16(a + 13);
    m->e_shift = RD(a + 15);
    m->blur = RD16(a + 16);
    for (uint8_t k = 0; k < 17; k++) m->vt[k] = (uint32_t)RD16(a + 18 + 2 * k) / n + RD16(a + 52 + 2 * k);
    m->base = a + 86;
    m->far_var = clampv(var_at(m, m->far));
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

#define MUL14(a, b) ((int16_t)(((int32_t)(a) * (b)) >> 14))

void ob_pose(ob_pose_t *p, int16_t yaw, int16_t pitch)
{
    int16_t ct = icos(pitch), st = isin(pitch), cy = icos(yaw), sy = isin(yaw);
    for (uint8_t i = 0; i < BAYES_N; i++) {
        int16_t cc = (int16_t)pgm_read_word(&OB_CC[i]), ss = (int16_t)pgm_read_word(&OB_SS[i]);
        int16_t cd = (int16_t)(((int32_t)cc * cy + (int32_t)ss * sy) >> 14);
        p->sd[i] = (int16_t)(((int32_t)ss * cy - (int32_t)cc * sy) >> 14);
        p->A[i] = MUL14(ct, cd);
        p->B[i] = MUL14(st, cd);
        p->C[i] = MUL14(st, ss);
        p->D[i] = MUL14(ct, ss);
    }
}

/* Expected reading (Q4 counts) and its variance (Q4 counts^2) of cell (i, j) from the pose in p. */
static uint16_t expect(const ob_model_t *m, const ob_pose_t *p, uint8_t i, uint8_t j, uint32_t *var)
{
    int16_t cb = (int16_t)pgm_read_word(&OB_CC[j]);
    int16_t fw = (int16_t)(MUL14(cb, p->A[i]) + p->C[j]);
    int16_t upv = (int16_t)(p->D[j] - MUL14(cb, p->B[i]));
    int16_t right = MUL14(cb, p->sd[i]);
    int16_t g = (int16_t)(16384 - fw);
    if (g < 0) g = 0;
    uint8_t k = (uint8_t)((uint16_t)g >> 7);
    if (k >= OB_F_N) goto outside;
    {
        uint16_t f0 = pgm_read_word(&OB_F[k]), f1 = pgm_read_word(&OB_F[k + 1]);
        uint16_t f = (uint16_t)(f0 + (uint16_t)(((uint16_t)(f1 - f0) * (uint8_t)(g & 127)) >> 7));
        int32_t dy = (((int32_t)right * (int32_t)f) >> 14) - m->org_y;
        int32_t dp = (((int32_t)upv * (int32_t)f) >> 14) - m->org_p;
        if (dy < 0 || dp < 0 || dy > 65535 || dp > 65535) goto outside;
        uint32_t py = ((uint32_t)(uint16_t)dy * m->inv) >> 16, pp = ((uint32_t)(uint16_t)dp * m->inv) >> 16;
        uint16_t iy = (uint16_t)(py >> 8), ip = (uint16_t)(pp >> 8);
        if (iy >= (uint16_t)(m->ny - 1) || ip >= (uint16_t)(m->np - 1)) goto outside;
        int16_t fy = (int16_t)(py & 255), fp = (int16_t)(pp & 255);
        uint16_t a0 = m->base + iy * m->np + ip;
        int16_t t00 = RD(a0), t01 = RD(a0 + 1), t10 = RD(a0 + m->np), t11 = RD(a0 + m->np + 1);
        uint16_t e;
        uint16_t g2 = 0;
        if (t00 == t01 && t00 == t10 && t00 == t11) {
            e = (uint16_t)(t00 << 8); /* a flat square: no interpolation, no gradient */
        } else {
            int32_t a = (int32_t)t00 * 256 + (int32_t)((int16_t)(t10 - t00) * fy);
            int32_t b = (int32_t)t01 * 256 + (int32_t)((int16_t)(t11 - t01) * fy);
            e = (uint16_t)(a + (((b - a) * fp) >> 8));
            int16_t gy = (int16_t)(t10 - t00 + t11 - t01), gp = (int16_t)(t01 - t00 + t11 - t10);
            uint32_t gg = (uint32_t)((int32_t)gy * gy) + (uint32_t)((int32_t)gp * gp);
            g2 = gg > 65535UL ? 65535U : (uint16_t)gg;
        }
        uint16_t e16 = (uint16_t)(((uint32_t)e * m->scale) >> 12);
        *var = clampv(var_at(m, e16) + (((uint32_t)g2 * m->blur) >> 16));
        return e16;
    }
outside:
    *var = m->far_var;
    return m->far;
}

static uint16_t likelihood(uint16_t b16, uint16_t e16, uint32_t var)
{
    /* variance bin: 8 per octave, vi = (msb - 2) * 8 + the 3 bits after the leading one */
    uint8_t vi;
    if (var < 8) {
        vi = (uint8_t)((var * 2) & 7);
    } else {
        uint8_t s = 0;
        uint32_t x = var;
        if (x >= 4096) { x >>= 8; s = 8; }
        uint16_t x16 = (uint16_t)x;
        while (x16 >= 16) { x16 >>= 1; s++; }
        vi = (uint8_t)((s + 1) * 8 + (x16 & 7));
    }
    uint16_t d = b16 > e16 ? b16 - e16 : e16 - b16;
    uint32_t z = ((uint32_t)d * pgm_read_word(&OB_RZ[vi])) >> 11;
    if (z >= 4096) return 1;
    uint16_t zz = (uint16_t)z;
    uint8_t k = (uint8_t)(zz >> 4);
    uint16_t t0 = pgm_read_word(&OB_TT[k]), t1 = pgm_read_word(&OB_TT[k + 1]);
    uint16_t lt = (uint16_t)(t0 - (uint16_t)(((uint16_t)(t0 - t1) * (uint8_t)(zz & 15)) >> 4));
    uint16_t l = (uint16_t)(((uint32_t)lt * pgm_read_word(&OB_NORM[vi])) >> 15);
    return l ? l : 1;
}

void ob_update(const ob_model_t *m, const ob_pose_t *p, uint16_t b16)
{
    uint16_t lfar = likelihood(b16, m->far, m->far_var);
    uint32_t pmax = (uint32_t)bel_none * lfar;
    uint16_t c = 0;
    for (uint8_t i = 0; i < BAYES_N; i++) {
        for (uint8_t j = 0; j < BAYES_N; j++, c++) {
            uint32_t v;
            uint16_t e = expect(m, p, i, j, &v);
            uint16_t l = (e == m->far && v == m->far_var) ? lfar : likelihood(b16, e, v);
            lik[c] = l;
            uint32_t q = (uint32_t)bel[c] * l;
            if (q > pmax) pmax = q;
        }
    }
    uint8_t t = 0, u = 0;
    uint32_t qm = pmax;
    while (qm >= 65536UL) { qm >>= 1; t++; }
    while (qm < 32768UL) { qm <<= 1; u++; }
    for (c = 0; c <= NCELLS; c++) {
        uint32_t q = c < NCELLS ? (uint32_t)bel[c] * lik[c] : (uint32_t)bel_none * lfar;
        q = t ? q >> t : q << u;
        uint16_t v = q ? (uint16_t)q : 1;
        if (c < NCELLS) bel[c] = v;
        else bel_none = v;
    }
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
     * lik[0..K) their indices, lik[K..2K) their weights */
    uint16_t mx = 0, live = 0;
    for (uint16_t c = 0; c < NCELLS; c++) if (bel[c] > mx) mx = bel[c];
    uint16_t thr = mx >> 10;
    if (thr < 1) thr = 1;
    for (uint16_t c = 0; c < NCELLS; c++) live += bel[c] >= thr;
    uint16_t step = (uint16_t)((live + OB_K_CELLS - 1) / OB_K_CELLS);
    uint32_t total = bel_none;
    uint16_t r = 0, np = 0;
    for (uint16_t c = 0; c < NCELLS; c++) {
        if (bel[c] < thr) continue;
        if (r++ % step == 0) {
            lik[np++] = c;
            total += (uint32_t)bel[c] * step;
        }
    }
    uint8_t sh = 0;
    while ((total >> sh) > 65535UL) sh++;
    uint16_t nk = 0;
    for (uint16_t k = 0; k < np; k++) {
        uint16_t w = (uint16_t)(((uint32_t)bel[lik[k]] * step) >> sh);
        if (w) {
            lik[nk] = lik[k];
            lik[OB_K_CELLS + nk] = w;
            nk++;
        }
    }
    uint16_t wn = (uint16_t)(bel_none >> sh);
    uint8_t best = 0;
    float bs = -1.0f;
    for (uint8_t cand = 0; cand < OB_N_CAND; cand++) {
        if (poll && poll()) return 0xFF;
        ob_pose(ps, ob_cand_yaw(cand), ob_cand_pitch(cand));
        uint32_t s0 = wn, s1 = (uint32_t)wn * m->far;
        uint64_t s2 = (uint64_t)s1 * m->far, sv = (uint64_t)wn * m->far_var;
        for (uint16_t k = 0; k < nk; k++) {
            uint16_t c = lik[k], w = lik[OB_K_CELLS + k];
            uint32_t v;
            uint16_t e = expect(m, ps, (uint8_t)(c / BAYES_N), (uint8_t)(c % BAYES_N), &v);
            uint32_t we = (uint32_t)w * e;
            s0 += w;
            s1 += we;
            s2 += (uint64_t)we * e;
            sv += (uint64_t)w * v;
        }
        uint64_t vv = (uint64_t)s0 * s2 - (uint64_t)s1 * s1;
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
