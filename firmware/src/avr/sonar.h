/* HC-SR04 style sonar: a 10 us trigger pulse, then the echo pulse width is
 * timed with INT0 (any edge) and micros(). */
#ifndef FW_SONAR_H
#define FW_SONAR_H

#include <stdbool.h>
#include <stdint.h>

void sonar_init(void);
void sonar_ping(void);
/* True once per completed echo, with its width in microseconds. */
bool sonar_poll(uint32_t *echo_us);
bool sonar_done(void);

#endif
