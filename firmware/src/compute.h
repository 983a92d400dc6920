/* The optional on-board compute requests: EIM and BAYES_UPDATE, timed with the cycle stamp. */
#ifndef SERES_COMPUTE_H
#define SERES_COMPUTE_H
#include <stdint.h>

void do_eim(const uint8_t *b);
void do_bayes_update(const uint8_t *b);

#endif
