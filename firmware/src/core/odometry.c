#include "odometry.h"

#include "config.h"

void odom_init(odometry_t *o, uint16_t raw_l, uint16_t raw_r)
{
    o->last_raw[0] = raw_l;
    o->last_raw[1] = raw_r;
    for (int i = 0; i < 2; i++) {
        o->dir[i] = 1;
        o->ticks[i] = 0;
        o->window[i] = 0;
    }
}

void odom_set_direction(odometry_t *o, int16_t cmd_l, int16_t cmd_r)
{
    if (cmd_l)
        o->dir[0] = cmd_l > 0 ? 1 : -1;
    if (cmd_r)
        o->dir[1] = cmd_r > 0 ? 1 : -1;
}

void odom_update(odometry_t *o, uint16_t raw_l, uint16_t raw_r)
{
    uint16_t raw[2] = {raw_l, raw_r};
    for (int i = 0; i < 2; i++) {
        uint16_t delta = (uint16_t)(raw[i] - o->last_raw[i]);
        o->last_raw[i] = raw[i];
        int32_t signed_delta = o->dir[i] > 0 ? (int32_t)delta : -(int32_t)delta;
        /* Cumulative count wraps like a hardware counter (defined via uint). */
        o->ticks[i] = (int32_t)((uint32_t)o->ticks[i] + (uint32_t)signed_delta);
        o->window[i] += signed_delta;
        /* A window that is never reported (w0) must not overflow. */
        if (o->window[i] > 1000000L || o->window[i] < -1000000L)
            o->window[i] = 0;
    }
}

int32_t odom_rpm_x100(int32_t ticks, uint32_t dt_ms, uint8_t sensors)
{
    if (dt_ms == 0 || sensors == 0)
        return 0;
    /* rpm = ticks / sensors / TICKS_PER_REV / (dt_ms / 60000); x100, rounded
     * half away from zero. 64-bit: ticks * 6e6 overflows 32 bits. */
    int64_t num = (int64_t)ticks * 6000000LL;
    int64_t den = (int64_t)dt_ms * TICKS_PER_REV * sensors;
    int64_t q = (num + (num >= 0 ? den / 2 : -den / 2)) / den;
    if (q > INT32_MAX)
        q = INT32_MAX;
    if (q < INT32_MIN)
        q = INT32_MIN;
    return (int32_t)q;
}

void odom_take_rpm(odometry_t *o, uint32_t dt_ms, int32_t *rpm_l_x100, int32_t *rpm_r_x100)
{
    *rpm_l_x100 = odom_rpm_x100(o->window[0], dt_ms, SENSORS_PER_SIDE);
    *rpm_r_x100 = odom_rpm_x100(o->window[1], dt_ms, SENSORS_PER_SIDE);
    o->window[0] = 0;
    o->window[1] = 0;
}
