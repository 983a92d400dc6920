/* The run-time settings (CONFIG_GET / CONFIG_SET): servo speed, settle time, ADC averaging. */
#ifndef SERES_SETTINGS_H
#define SERES_SETTINGS_H
#include <stdint.h>

extern uint16_t cfg_speed;  /* servo slew, centidegrees per second */
extern uint16_t cfg_settle; /* settle time after a move, ms */
extern uint8_t cfg_avg;     /* ADC conversions averaged per sample */

/* CONFIG with the value of key (a known key) */
void reply_config(uint8_t key);
void do_config_set(const uint8_t *b);

#endif
