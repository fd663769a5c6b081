#include "adc.h"

#include <avr/io.h>

#include "board.h"

static uint8_t current;
static bool busy;
static uint32_t last_start;

static void start(uint8_t ch)
{
    current = ch;
    ADMUX = _BV(REFS0) | ch; /* AVCC reference */
    ADCSRA |= _BV(ADSC);
    busy = true;
}

void adc_init(void)
{
    /* 16 MHz / 128 = 125 kHz ADC clock (50..200 kHz for full resolution). */
    ADCSRA = _BV(ADEN) | _BV(ADPS2) | _BV(ADPS1) | _BV(ADPS0);
    DIDR0 = _BV(ADC2D); /* ADC6 has no digital buffer anyway */
    busy = false;
    current = ADC_CH_BATTERY;
    last_start = 0;
}

bool adc_poll(uint32_t now_ms, uint8_t *channel, uint16_t *value)
{
    bool got = false;
    if (busy && !(ADCSRA & _BV(ADSC))) {
        *channel = current;
        *value = ADC; /* reads ADCL then ADCH */
        busy = false;
        got = true;
    }
    if (!busy && now_ms != last_start) {
        last_start = now_ms;
        start(current == ADC_CH_BUMPER ? ADC_CH_BATTERY : ADC_CH_BUMPER);
    }
    return got;
}
