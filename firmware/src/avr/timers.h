/* Timer0: 976 Hz fast PWM for the right motor and the millisecond clock
 * (overflow interrupt, as Arduino's millis()). Timer1 (8-bit fast PWM):
 * left motor. Timer2: front LEDs. */
#ifndef FW_TIMERS_H
#define FW_TIMERS_H

#include <stdint.h>

typedef enum { PWM_L1, PWM_L2, PWM_R1, PWM_R2, PWM_LED_LF, PWM_LED_RF } pwm_ch_t;

void timers_init(void);
uint32_t millis(void);
uint32_t micros(void);
/* 0 and 255 disconnect the timer and drive the pin low/high, so "off" has
 * no glitch pulse and "brake" is a solid high. */
void pwm_write(pwm_ch_t ch, uint8_t duty);

#endif
