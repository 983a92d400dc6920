#include <math.h>

#include "eim.h"

#define UNIT 5000.0f /* 1.0 = 50 degrees: keeps the float arithmetic near unit scale */

typedef struct {
    float h, k, a, b;
    float ia, ib; /* 1/a, 1/b */
} ell_t;

static float px[EIM_MAX_POINTS], py[EIM_MAX_POINTS];
static uint8_t np_;

/* c[i] is the coefficient of x^i */
static float peval(const float *c, uint8_t deg, float x)
{
    float v = c[deg];
    while (deg--) v = v * x + c[deg];
    return v;
}

/* value and derivative in one Horner pass */
static float peval2(const float *c, uint8_t deg, float x, float *df)
{
    float v = c[deg], d = 0.0f;
    while (deg--) {
        d = d * x + v;
        v = v * x + c[deg];
    }
    *df = d;
    return v;
}

/* Root of c in [lo, hi], where c is monotonic and changes sign (flo, fhi of opposite signs):
 * regula-falsi start, then Newton steps kept inside the shrinking bracket (bisection otherwise). */
static float bracket_root(const float *c, uint8_t deg, float lo, float hi, float flo, float fhi, float xtol)
{
    float x = lo - flo * (hi - lo) / (fhi - flo);
    if (!(x > lo && x < hi)) x = 0.5f * (lo + hi);
    for (uint8_t it = 0; it < 24; it++) {
        float dfx, fx = peval2(c, deg, x, &dfx);
        if (fx == 0.0f) return x;
        if ((fx < 0.0f) == (flo < 0.0f)) lo = x;
        else hi = x;
        float nx = (dfx != 0.0f) ? x - fx / dfx : lo - 1.0f;
        if (!(nx > lo && nx < hi)) nx = 0.5f * (lo + hi); /* Newton left the bracket: bisect */
        if (fabsf(nx - x) < xtol || hi - lo < xtol) return nx;
        x = nx;
    }
    return x;
}

/* Real roots of c2 x^2 + c1 x + c0 in [lo, hi], sorted. With tol > 0 a vertex within tol of zero
 * counts as a (double) root. */
static uint8_t quad_roots(const float *c, float lo, float hi, float tol, float *roots)
{
    float a = c[2], b = c[1], k = c[0];
    uint8_t n = 0;
    float r[2];
    if (fabsf(a) <= 1e-7f * (fabsf(b) + fabsf(k))) {
        if (b == 0.0f) return 0;
        r[n++] = -k / b;
    } else {
        float disc = b * b - 4.0f * a * k;
        if (disc < 0.0f) {
            float v = -b / (2.0f * a);
            if (tol > 0.0f && fabsf(peval(c, 2, v)) <= tol) r[n++] = v;
        } else {
            float q = -0.5f * (b + copysignf(sqrtf(disc), b));
            r[n++] = q / a;
            if (q != 0.0f) r[n++] = k / q;
            if (n == 2 && r[1] < r[0]) {
                float t = r[0];
                r[0] = r[1];
                r[1] = t;
            }
        }
    }
    uint8_t m = 0;
    for (uint8_t i = 0; i < n; i++)
        if (r[i] >= lo && r[i] <= hi) roots[m++] = r[i];
    return m;
}

/* Sorted real roots of c (degree <= 4) in [lo, hi]; returns the count. Between the roots of c'
 * (found recursively) c is monotonic, so each sign change brackets exactly one root. Tangencies
 * (double roots) are caught as critical points where |c| is within `tol` of zero. */
static uint8_t poly_roots(const float *c, uint8_t deg, float lo, float hi, float tol, float *roots)
{
    if (deg == 0) return 0;
    if (deg <= 2) {
        float q[3] = { c[0], c[1], deg == 2 ? c[2] : 0.0f };
        return quad_roots(q, lo, hi, tol, roots);
    }
    float br[6];
    uint8_t nb = 0, nr = 0;
    br[nb++] = lo;
    {
        float d[4], cr[4];
        for (uint8_t i = 0; i < deg; i++) d[i] = (float)(i + 1) * c[i + 1];
        uint8_t nc = poly_roots(d, (uint8_t)(deg - 1), lo, hi, 0.0f, cr);
        for (uint8_t i = 0; i < nc; i++) br[nb++] = cr[i];
    }
    br[nb++] = hi;
    float fprev = peval(c, deg, br[0]);
    if (fprev == 0.0f || (tol > 0.0f && fabsf(fprev) <= tol)) roots[nr++] = br[0];
    for (uint8_t i = 1; i < nb; i++) {
        float f = peval(c, deg, br[i]);
        if (fprev != 0.0f && f != 0.0f && ((fprev < 0.0f) != (f < 0.0f)))
            /* roots of c to 1e-5 units = 5e-4 degrees; critical points (tol == 0) need less */
            roots[nr++] = bracket_root(c, deg, br[i - 1], br[i], fprev, f, tol > 0.0f ? 1e-5f : 5e-4f);
        else if (f == 0.0f || (tol > 0.0f && fabsf(f) <= tol))
            roots[nr++] = br[i]; /* exact root, or a tangency at a critical point */
        fprev = f;
    }
    uint8_t m = 0; /* drop near-duplicates (sorted by construction) */
    for (uint8_t i = 0; i < nr; i++) {
        if (m && fabsf(roots[i] - roots[m - 1]) < 1e-5f) continue;
        roots[m++] = roots[i];
    }
    return m;
}

static float sq(float x) { return x * x; }

static void add_point(float x, float y, uint8_t first_of_pair)
{
    for (uint8_t i = first_of_pair; i < np_; i++) /* the same intersection twice from one pair */
        if (fabsf(px[i] - x) < 2e-4f && fabsf(py[i] - y) < 2e-4f) return;
    if (np_ < EIM_MAX_POINTS) {
        px[np_] = x;
        py[np_] = y;
        np_++;
    }
}

/* For a phi root y, the theta on ellipse 1 that also lies on ellipse 2. */
static void back_substitute(const ell_t *e1, const ell_t *e2, float y, uint8_t first)
{
    float t = 1.0f - sq((y - e1->k) * e1->ib);
    if (t < -1e-3f) return;
    if (t < 0.0f) t = 0.0f;
    float s = e1->a * sqrtf(t);
    for (int8_t sign = 1; sign >= -1; sign -= 2) {
        float x = e1->h + (float)sign * s;
        float r = sq((x - e2->h) * e2->ia) + sq((y - e2->k) * e2->ib) - 1.0f;
        if (fabsf(r) < 2e-3f) add_point(x, y, first);
        if (s == 0.0f) break;
    }
}

static void intersect(const ell_t *e1, const ell_t *e2)
{
    /* ellipse i as A_i x^2 + B_i x + C_i(y) = 0 with C_i(y) = c2 y^2 + c1 y + c0 */
    float A1 = sq(e1->ia), A2 = sq(e2->ia);
    float B1 = -2.0f * e1->h * A1, B2 = -2.0f * e2->h * A2;
    float c1[3], c2[3];
    const ell_t *e[2] = { e1, e2 };
    for (uint8_t i = 0; i < 2; i++) {
        float *c = i ? c2 : c1;
        float ib2 = sq(e[i]->ib);
        c[2] = ib2;
        c[1] = -2.0f * e[i]->k * ib2;
        c[0] = sq(e[i]->h * e[i]->ia) + sq(e[i]->k) * ib2 - 1.0f; /* the -1 the paper's (3) lacks */
    }
    /* Res = (A1 C2 - A2 C1)^2 - (A1 B2 - A2 B1)(B1 C2 - B2 C1) */
    float P[3], R[3], q[5];
    for (uint8_t i = 0; i < 3; i++) {
        P[i] = A1 * c2[i] - A2 * c1[i];
        R[i] = B1 * c2[i] - B2 * c1[i];
    }
    float Q = A1 * B2 - A2 * B1;
    float lo = fmaxf(e1->k - e1->b, e2->k - e2->b), hi = fminf(e1->k + e1->b, e2->k + e2->b);
    if (lo > hi + 2e-4f) return;
    lo -= 1e-4f; /* roots at an ellipse's top or bottom must not fall off the range */
    hi += 1e-4f;
    float roots[4];
    uint8_t nr;
    uint8_t first = np_;
    if (fabsf(Q) <= 1e-6f * (fabsf(A1 * B2) + fabsf(A2 * B1) + 1e-30f)) {
        /* same yaw (h1 == h2): Res = P^2, the quartic's roots are P's (all double) */
        nr = poly_roots(P, 2, lo, hi, 1e-6f * (fabsf(P[0]) + fabsf(P[1]) + fabsf(P[2])), roots);
    } else {
        q[4] = P[2] * P[2];
        q[3] = 2.0f * P[2] * P[1];
        q[2] = P[1] * P[1] + 2.0f * P[2] * P[0] - Q * R[2];
        q[1] = 2.0f * P[1] * P[0] - Q * R[1];
        q[0] = P[0] * P[0] - Q * R[0];
        float scale = fabsf(q[0]) + fabsf(q[1]) + fabsf(q[2]) + fabsf(q[3]) + fabsf(q[4]);
        if (scale == 0.0f) return; /* identical ellipses */
        uint8_t deg = 4;
        while (deg > 0 && fabsf(q[deg]) <= 1e-7f * scale) deg--;
        nr = poly_roots(q, deg, lo, hi, 1e-6f * scale, roots);
    }
    for (uint8_t i = 0; i < nr; i++) back_substitute(e1, e2, roots[i], first);
}

static int16_t to_cdeg(float u)
{
    float c = u * UNIT;
    return (int16_t)(c >= 0.0f ? c + 0.5f : c - 0.5f);
}

void eim_solve(const int16_t in[EIM_READINGS][4], eim_result_t *out)
{
    ell_t e[EIM_READINGS];
    for (uint8_t i = 0; i < EIM_READINGS; i++) {
        e[i].h = (float)in[i][0] / UNIT;
        e[i].k = (float)in[i][1] / UNIT;
        e[i].a = (float)in[i][2] / UNIT;
        e[i].b = (float)in[i][3] / UNIT;
        e[i].ia = 1.0f / e[i].a;
        e[i].ib = 1.0f / e[i].b;
    }
    np_ = 0;
    for (uint8_t i = 0; i < EIM_READINGS; i++)
        for (uint8_t j = (uint8_t)(i + 1); j < EIM_READINGS; j++) intersect(&e[i], &e[j]);

    out->points = np_;
    out->kept = np_;
    out->status = np_ >= 3 ? EIM_OK : EIM_INSUFFICIENT;
    if (np_ == 0) {
        out->yaw_cdeg = out->pitch_cdeg = 0;
        return;
    }
    float cx = 0, cy = 0;
    for (uint8_t i = 0; i < np_; i++) {
        cx += px[i];
        cy += py[i];
    }
    cx /= np_;
    cy /= np_;
    float d[EIM_MAX_POINTS], mean = 0;
    for (uint8_t i = 0; i < np_; i++) {
        d[i] = sqrtf(sq(px[i] - cx) + sq(py[i] - cy));
        mean += d[i];
    }
    mean /= np_;
    float sx = 0, sy = 0;
    uint8_t kept = 0;
    for (uint8_t i = 0; i < np_; i++) {
        if (d[i] <= mean * 1.000001f + 1e-9f) {
            sx += px[i];
            sy += py[i];
            kept++;
        }
    }
    out->kept = kept;
    out->yaw_cdeg = to_cdeg(sx / kept);
    out->pitch_cdeg = to_cdeg(sy / kept);
}
