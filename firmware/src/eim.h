/* Elliptical Intersection Method (Payne et al., section 2) in single-precision float.
 *
 * Each reading i is a pose (h_i, k_i) and the semi-axes (a_i, b_i) that the sensor model gives for its
 * brightness: the ellipse (theta-h)^2/a^2 + (phi-k)^2/b^2 = 1. Unlike the paper's Eq. (1) and matrix (3)
 * (see the erratum in firmware/README.md), each ellipse equation is set to 1: for every pair the
 * Sylvester resultant of the two quadratics in theta is a quartic in phi whose real roots, found by
 * bracketing between the critical points and safeguarded Newton, are back-substituted for theta.
 * Clustering as the paper: centre of mass, drop points farther than the mean distance, recompute. */
#ifndef SERES_EIM_H
#define SERES_EIM_H
#include <stdint.h>

#define EIM_READINGS 3
#define EIM_MAX_POINTS 12

enum { EIM_OK = 0, EIM_INSUFFICIENT = 1 };

typedef struct {
    int16_t yaw_cdeg, pitch_cdeg; /* cluster centre */
    uint8_t points;               /* intersections found (all pairs) */
    uint8_t kept;                 /* points left after dropping the far ones */
    uint8_t status;               /* EIM_OK, or EIM_INSUFFICIENT when fewer than 3 intersections */
} eim_result_t;

/* in[i] = { h_cdeg, k_cdeg, a_cdeg, b_cdeg }, a and b > 0. */
void eim_solve(const int16_t in[EIM_READINGS][4], eim_result_t *out);

#endif
