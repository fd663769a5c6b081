/*
 * The whole robot as one portable state machine.
 *
 * The HAL feeds it inputs (received bytes, raw encoder counters, ADC
 * samples, sonar echo times), calls robot_tick() often (every main-loop
 * pass, at least once per millisecond), and gets outputs back through the
 * robot_io_t callbacks. Nothing here touches hardware, so the host unit
 * tests and the fuzz target run exactly the code that runs on the AVR.
 */
#ifndef FW_ROBOT_H
#define FW_ROBOT_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "motor.h"
#include "odometry.h"
#include "protocol.h"
#include "safety.h"
#include "sensors.h"

typedef struct {
    uint8_t front;   /* front LEDs PWM 0..255 */
    bool left_rear;  /* left indicator / left back LED pin */
    bool right_rear; /* right indicator / right back LED pin */
    bool y, g, b;    /* status LEDs */
} robot_lights_t;

typedef struct {
    void *ctx;
    /* Queue a whole line; return false (and queue nothing) if it does not
     * fit. Never blocks. */
    bool (*write)(void *ctx, const char *data, size_t len);
    void (*motors)(void *ctx, motor_pwm_t left, motor_pwm_t right);
    void (*lights)(void *ctx, const robot_lights_t *lights);
    /* Fire the sonar trigger; the HAL answers with robot_on_sonar_echo(). */
    void (*sonar_ping)(void *ctx);
} robot_io_t;

typedef struct {
    robot_io_t io;
    line_reader_t reader;
    safety_t safety;
    odometry_t odom;
    battery_t battery;

    int16_t cmd[2]; /* applied command per side */
    zero_mode_t zero_mode;
    motor_pwm_t pwm[2];
    bool pwm_sent;

    uint32_t sonar_ms, voltage_ms, wheel_ms; /* report intervals, 0 = off */
    uint32_t t_sonar, t_voltage, t_wheel, t_indicator, t_ping;

    bool ping_pending;
    bool sonar_have;
    uint16_t sonar_cm;
    bool sonar_refusing; /* an "eso" was sent and still applies */

    uint8_t bump_run; /* consecutive bumper samples above noise */
    uint16_t bump_samples[BUMPER_SAMPLES];

    bool ind_l, ind_r, blink_on;
    uint8_t light_front, light_back;
    bool led_y, led_g, led_b;
    robot_lights_t lights;
    bool lights_sent;

    uint16_t tx_dropped;
} robot_t;

/* Boot: sends "r". raw_l/raw_r: the HAL's pulse counters right now. */
void robot_init(robot_t *r, const robot_io_t *io, uint32_t now_ms, uint16_t raw_l, uint16_t raw_r);
void robot_rx(robot_t *r, uint8_t byte, uint32_t now_ms);
void robot_handle(robot_t *r, const msg_t *m, uint32_t now_ms);
void robot_on_pulses(robot_t *r, uint16_t raw_l, uint16_t raw_r);
void robot_on_battery_adc(robot_t *r, uint16_t raw);
void robot_on_bumper_adc(robot_t *r, uint16_t raw, uint32_t now_ms);
void robot_on_sonar_echo(robot_t *r, uint32_t echo_us, uint32_t now_ms);
void robot_tick(robot_t *r, uint32_t now_ms);

#endif
