#include "sensors.h"

#include <string.h>

void battery_init(battery_t *b)
{
    memset(b, 0, sizeof *b);
}

int32_t battery_raw_to_cv(uint32_t raw)
{
    return (int32_t)(((int32_t)raw * ADC_REF_CV * VOLTAGE_DIVIDER + ADC_MAX / 2) / ADC_MAX);
}

int32_t battery_cv(const battery_t *b)
{
    uint32_t sum = 0;
    if (b->count == 0)
        return 0;
    for (uint8_t i = 0; i < b->count; i++)
        sum += b->samples[i];
    /* Average in raw units first (x100 for precision), then scale. */
    return (int32_t)(((int64_t)sum * ADC_REF_CV * VOLTAGE_DIVIDER + (int64_t)b->count * ADC_MAX / 2) /
                     ((int64_t)b->count * ADC_MAX));
}

bool battery_add(battery_t *b, uint16_t raw)
{
    b->samples[b->idx] = raw > ADC_MAX ? (uint16_t)ADC_MAX : raw;
    b->idx = (uint8_t)((b->idx + 1) % VOLTAGE_SAMPLES);
    if (b->count < VOLTAGE_SAMPLES)
        b->count++;
    /* Judge only a full average, so one boot-time sample cannot flap it. */
    if (b->count < VOLTAGE_SAMPLES)
        return false;
    int32_t cv = battery_cv(b);
    bool was = b->low;
    /* Below VOLTAGE_MIN there is no battery at all (USB power): not "low". */
    if (!b->low && cv >= VOLTAGE_MIN_CV && cv < VOLTAGE_LOW_CV)
        b->low = true;
    else if (b->low && (cv >= VOLTAGE_LOW_CV + VOLTAGE_LOW_HYST_CV || cv < VOLTAGE_MIN_CV))
        b->low = false;
    return b->low != was;
}

/* Stock RTR_TT ladder, highest first (af = all front, bf = both front). */
static const bump_step_t ladder[] = {
    {951, BUMP_LF | BUMP_RF | BUMP_CF, "af"},
    {903, BUMP_LF | BUMP_RF, "bf"},
    {867, BUMP_CF, "cf"},
    {825, BUMP_LF, "lf"},
    {786, BUMP_RF, "rf"},
    {745, BUMP_LB | BUMP_RB, "bb"},
    {607, BUMP_LB, "lb"},
    {561, BUMP_RB, "rb"},
};

bump_step_t bumper_classify(uint16_t raw)
{
    bump_step_t none = {raw, 0, NULL};
    bump_step_t unknown = {raw, BUMP_UNKNOWN, "??"};
    if (raw <= BUMPER_NOISE)
        return none;
    for (size_t i = 0; i < sizeof ladder / sizeof ladder[0]; i++) {
        int32_t d = (int32_t)raw - (int32_t)ladder[i].raw;
        if (d >= -BUMPER_EPS && d <= BUMPER_EPS) {
            bump_step_t s = ladder[i];
            s.raw = raw;
            return s;
        }
    }
    return unknown;
}

uint16_t bumper_raw_for_code(const char *code)
{
    for (size_t i = 0; i < sizeof ladder / sizeof ladder[0]; i++)
        if (strcmp(code, ladder[i].code) == 0)
            return ladder[i].raw;
    return 0;
}

uint16_t sonar_us_to_cm(uint32_t echo_us)
{
    /* Speed of sound 343 m/s, there and back: cm = us * 0.01715 (stock). */
    uint32_t cm = (uint32_t)(((uint64_t)echo_us * 1715u) / 100000u);
    return cm > SONAR_MAX_CM ? (uint16_t)SONAR_MAX_CM : (uint16_t)cm;
}
