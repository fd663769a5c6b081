/* Motor command -> the two PWM duties of one H-bridge side (L298N-style:
 * pin 1 high drives backward, pin 2 high drives forward, both low coasts,
 * both high brakes), as the stock firmware drives them. */
#ifndef FW_MOTOR_H
#define FW_MOTOR_H

#include <stdbool.h>
#include <stdint.h>

typedef enum { ZERO_COAST = 0, ZERO_BRAKE = 1 } zero_mode_t;

typedef struct {
    uint8_t pin1; /* backward duty 0..255 */
    uint8_t pin2; /* forward duty 0..255 */
} motor_pwm_t;

/* cmd is clamped to -255..255 (the parser already refuses anything else). */
motor_pwm_t motor_pwm(int16_t cmd, zero_mode_t zero);
/* Both pins high: active braking, whatever the command. */
motor_pwm_t motor_brake(void);
bool motor_pwm_equal(motor_pwm_t a, motor_pwm_t b);

#endif
