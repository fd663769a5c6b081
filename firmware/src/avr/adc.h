/* Round-robin ADC sampling of the bumper ladder and the battery divider,
 * one conversion per millisecond (polled: no interrupt needed). */
#ifndef FW_ADC_H
#define FW_ADC_H

#include <stdbool.h>
#include <stdint.h>

void adc_init(void);
/* Call every loop pass. When a conversion finished, returns true with its
 * channel and value, and starts the next one (at most once per ms). */
bool adc_poll(uint32_t now_ms, uint8_t *channel, uint16_t *value);

#endif
