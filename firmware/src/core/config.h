/*
 * Compile-time description of the robot body.
 *
 * The defaults describe the OpenBot "RTR_TT" body (the stock firmware's most
 * complete ATmega328P configuration: voltage divider, indicators, sonar,
 * bumper ladder, front and back speed sensors, front/back/status LEDs), so a
 * stock host sees the body it expects.  Everything here is plain C so the
 * host unit tests, the fuzz target and the AVR build share one definition.
 */
#ifndef FW_CONFIG_H
#define FW_CONFIG_H

#define ROBOT_TYPE "RTR_TT"

/* Serial line buffer: same size as the stock firmware's MAX_MSG_SZ. */
#define LINE_MAX_LEN 32u
/* A partial line older than this is dropped, so a host that died mid-line
 * cannot glue its garbage onto the next (valid) line. */
#define LINE_STALE_MS 100u

/* Largest interval/timeout accepted by h, s, v, w, b (ms). */
#define MS_ARG_MAX 60000L
/* Non-zero report intervals are raised to this, so a tiny interval cannot
 * saturate the 115200 baud link (a w+t pair is ~30 bytes = 2.6 ms). */
#define REPORT_MIN_MS 20u

/* Stock defaults (openbot.ino): reports every second, bumper reset 750 ms,
 * indicators blink at 500 ms, heartbeat disabled until the host sends h. */
#define DEFAULT_SONAR_MS 1000u
#define DEFAULT_VOLTAGE_MS 1000u
#define DEFAULT_WHEEL_MS 1000u
#define DEFAULT_BUMPER_MS 750u
#define INDICATOR_MS 500u

/* Odometry: optical disk with 20 holes, one sensor per wheel, two wheels
 * (front and back) per side. rpm is averaged over the side's sensors. */
#define TICKS_PER_REV 20
#define SENSORS_PER_SIDE 2

/* Battery: 10-bit ADC against AVCC = 5 V through a (30k+10k)/10k divider. */
#define ADC_MAX 1023L
#define ADC_REF_CV 500L /* centivolts */
#define VOLTAGE_DIVIDER 4L
#define VOLTAGE_MIN_CV 250 /* below this: no battery (USB powered) */
#define VOLTAGE_LOW_CV 900
#define VOLTAGE_MAX_CV 1260
#define VOLTAGE_LOW_HYST_CV 20 /* leave "low" only above LOW + HYST */
#define VOLTAGE_SAMPLES 10

/* Sonar (HC-SR04 style). */
#define SONAR_MAX_CM 300u
#define STOP_DISTANCE_CM 10u
#define SONAR_PING_MS 60u    /* measurement cadence, independent of s<ms> */
#define SONAR_TIMEOUT_MS 25u /* no echo by then = 300 cm (stock: 18 ms) */

/* Bumper: resistor ladder on one ADC pin (stock RTR_TT values). */
#define BUMPER_NOISE 512
#define BUMPER_EPS 10
#define BUMPER_SAMPLES 3 /* consecutive samples above noise to trigger */

#endif
