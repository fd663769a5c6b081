/*
 * The safety machine. It never drives the motors itself; it answers two
 * questions for robot.c: "may this command be applied now?" and "did a
 * timer just expire?". Its state, in short:
 *
 *   heartbeat: OFF (boot, until the first h) -> ARMED (h<ms> received)
 *              ARMED --(no h for ms)--> EXPIRED: motors stop, every non-zero
 *              command refused; EXPIRED --(h<ms>)--> ARMED.
 *   bumper:    CLEAR --(bump)--> BUMPED: motors brake, only stopping or
 *              moving away from the hit side is allowed;
 *              BUMPED --(reset time passes)--> CLEAR.
 *   sonar:     forward motion (both sides > 0) is refused while the latest
 *              distance is <= STOP_DISTANCE_CM.
 */
#ifndef FW_SAFETY_H
#define FW_SAFETY_H

#include <stdbool.h>
#include <stdint.h>

typedef enum { HB_OFF = 0, HB_ARMED, HB_EXPIRED } hb_state_t;

typedef struct {
    hb_state_t hb;
    uint32_t hb_timeout_ms;
    uint32_t hb_last_ms;

    bool sonar_valid;
    uint16_t sonar_cm;

    bool bumped;
    uint8_t bump_mask;
    uint32_t bump_since_ms;
    uint32_t bump_reset_ms;
} safety_t;

typedef enum {
    SAFE_ALLOW = 0,
    SAFE_REFUSE_HEARTBEAT,
    SAFE_REFUSE_BUMP,
    SAFE_REFUSE_SONAR,
} safety_verdict_t;

enum {
    SAFETY_EV_HB_EXPIRED = 1 << 0,
    SAFETY_EV_BUMP_RESET = 1 << 1,
};

void safety_init(safety_t *s, uint32_t bump_reset_ms);
void safety_heartbeat(safety_t *s, uint32_t timeout_ms, uint32_t now_ms);
void safety_set_sonar(safety_t *s, uint16_t cm);
void safety_set_bump_reset(safety_t *s, uint32_t ms);
/* A bump was detected. Returns true if it starts a new bump event (a bump
 * while already BUMPED is the same event, as in the stock firmware). */
bool safety_bump(safety_t *s, uint8_t mask, uint32_t now_ms);
/* Advance timers; returns SAFETY_EV_* bits for the transitions taken. */
uint8_t safety_tick(safety_t *s, uint32_t now_ms);
/* May the command (l, r) be applied now? */
safety_verdict_t safety_check(const safety_t *s, int16_t l, int16_t r);
bool safety_sonar_blocks(const safety_t *s, int16_t l, int16_t r);

#endif
