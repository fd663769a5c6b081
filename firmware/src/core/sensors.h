/* Conversions of raw sensor readings: battery ADC -> volts (moving average
 * with a low-battery flag), bumper ladder ADC -> which switches, sonar echo
 * time -> cm. */
#ifndef FW_SENSORS_H
#define FW_SENSORS_H

#include <stdbool.h>
#include <stdint.h>

#include "config.h"

typedef struct {
    uint16_t samples[VOLTAGE_SAMPLES];
    uint8_t idx;
    uint8_t count;
    bool low;
} battery_t;

void battery_init(battery_t *b);
/* Add one raw 10-bit sample. Returns true when the low flag changed. */
bool battery_add(battery_t *b, uint16_t raw);
/* Average of the samples so far, in centivolts (0 before any sample). */
int32_t battery_cv(const battery_t *b);
int32_t battery_raw_to_cv(uint32_t raw);

/* Bumper switches as a bit mask. */
enum {
    BUMP_LF = 1 << 0,
    BUMP_RF = 1 << 1,
    BUMP_CF = 1 << 2,
    BUMP_LB = 1 << 3,
    BUMP_RB = 1 << 4,
    BUMP_UNKNOWN = 1 << 7, /* above noise but matches no ladder step */
};
#define BUMP_FRONT (BUMP_LF | BUMP_RF | BUMP_CF)
#define BUMP_BACK (BUMP_LB | BUMP_RB)

typedef struct {
    uint16_t raw;
    uint8_t mask;
    const char *code; /* what 'b' reports: af bf cf lf rf bb lb rb */
} bump_step_t;

/* Ladder step for a raw reading; mask 0 and code NULL when below noise. */
bump_step_t bumper_classify(uint16_t raw);
/* ADC value the ladder produces for a code ("lf", ...), 0 when unknown:
 * used by the tests and, mirrored in emu/, by the emulator. */
uint16_t bumper_raw_for_code(const char *code);

/* Echo pulse width (us) -> distance (cm), clamped to SONAR_MAX_CM. */
uint16_t sonar_us_to_cm(uint32_t echo_us);

#endif
