#include <avr/io.h>
#include <avr/wdt.h>

#include "adc.h"

void adc_init(void)
{
    ADMUX = _BV(REFS0);                               /* AVCC reference, right adjusted, ADC0 */
    ADCSRA = _BV(ADEN) | _BV(ADPS2) | _BV(ADPS0);     /* enable, clk/32 = 125 kHz */
    DDRF &= (uint8_t)~0x0F;
    PORTF &= (uint8_t)~0x0F;                           /* no pull-ups on the detector inputs */
}

uint16_t adc_convert(uint8_t channel)
{
    ADMUX = (uint8_t)(_BV(REFS0) | (channel & 0x07));
    ADCSRA |= _BV(ADSC);
    while (ADCSRA & _BV(ADSC)) {
    }
    return ADC; /* ADCL first, then ADCH */
}

uint16_t adc_sample(uint8_t channel, uint8_t average)
{
    uint16_t sum = 0; /* 64 x 1023 fits */
    for (uint8_t i = 0; i < average; i++) sum += adc_convert(channel);
    wdt_reset();
    return (uint16_t)((sum + average / 2) / average);
}
