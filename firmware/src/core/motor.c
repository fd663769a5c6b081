#include "motor.h"

motor_pwm_t motor_pwm(int16_t cmd, zero_mode_t zero)
{
    motor_pwm_t p = {0, 0};
    if (cmd > 255)
        cmd = 255;
    if (cmd < -255)
        cmd = -255;
    if (cmd > 0)
        p.pin2 = (uint8_t)cmd;
    else if (cmd < 0)
        p.pin1 = (uint8_t)(-cmd);
    else if (zero == ZERO_BRAKE)
        p = motor_brake();
    return p;
}

motor_pwm_t motor_brake(void)
{
    motor_pwm_t p = {255, 255};
    return p;
}

bool motor_pwm_equal(motor_pwm_t a, motor_pwm_t b)
{
    return a.pin1 == b.pin1 && a.pin2 == b.pin2;
}
