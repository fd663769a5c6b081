/* Wheel odometry from single-channel optical encoders.
 *
 * The sensors cannot tell direction, so (as in the stock firmware) each
 * pulse takes the sign of the direction the side is being driven in; while
 * a side coasts with a zero command it keeps its last direction. */
#ifndef FW_ODOMETRY_H
#define FW_ODOMETRY_H

#include <stdint.h>

enum { SIDE_LEFT = 0, SIDE_RIGHT = 1 };

typedef struct {
    uint16_t last_raw[2]; /* free-running pulse counters from the HAL */
    int8_t dir[2];        /* +1 / -1 */
    int32_t ticks[2];     /* signed cumulative ticks (extension 't') */
    int32_t window[2];    /* signed ticks since the last rpm report */
} odometry_t;

void odom_init(odometry_t *o, uint16_t raw_l, uint16_t raw_r);
/* Tell odometry which way each side is driven (sign of the command). */
void odom_set_direction(odometry_t *o, int16_t cmd_l, int16_t cmd_r);
/* Fold in the HAL's raw counters (wrap-safe, any number of pulses < 65536). */
void odom_update(odometry_t *o, uint16_t raw_l, uint16_t raw_r);
/* rpm * 100 of `ticks` counted over `dt_ms` by `sensors` sensors. */
int32_t odom_rpm_x100(int32_t ticks, uint32_t dt_ms, uint8_t sensors);
/* rpm*100 of both sides over dt_ms, then restart the window. */
void odom_take_rpm(odometry_t *o, uint32_t dt_ms, int32_t *rpm_l_x100, int32_t *rpm_r_x100);

#endif
