/* Dock-face detectors on ADC0..3, AVCC (5 V) reference, 125 kHz ADC clock (~104 us per conversion). */
#ifndef SERES_ADC_H
#define SERES_ADC_H
#include <stdint.h>

void adc_init(void);
uint16_t adc_convert(uint8_t channel);                 /* one 10-bit conversion */
uint16_t adc_sample(uint8_t channel, uint8_t average); /* mean of `average` conversions, rounded */

#endif
