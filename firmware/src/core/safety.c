#include "safety.h"

#include "config.h"
#include "sensors.h"

void safety_init(safety_t *s, uint32_t bump_reset_ms)
{
    s->hb = HB_OFF;
    s->hb_timeout_ms = 0;
    s->hb_last_ms = 0;
    s->sonar_valid = false;
    s->sonar_cm = SONAR_MAX_CM;
    s->bumped = false;
    s->bump_mask = 0;
    s->bump_since_ms = 0;
    s->bump_reset_ms = bump_reset_ms;
}

void safety_heartbeat(safety_t *s, uint32_t timeout_ms, uint32_t now_ms)
{
    s->hb = HB_ARMED;
    s->hb_timeout_ms = timeout_ms;
    s->hb_last_ms = now_ms;
}

void safety_set_sonar(safety_t *s, uint16_t cm)
{
    s->sonar_valid = true;
    s->sonar_cm = cm;
}

void safety_set_bump_reset(safety_t *s, uint32_t ms)
{
    s->bump_reset_ms = ms;
}

bool safety_bump(safety_t *s, uint8_t mask, uint32_t now_ms)
{
    if (s->bumped)
        return false;
    s->bumped = true;
    s->bump_mask = mask;
    s->bump_since_ms = now_ms;
    return true;
}

uint8_t safety_tick(safety_t *s, uint32_t now_ms)
{
    uint8_t ev = 0;
    /* Unsigned differences: correct across the 49-day millis() wrap. */
    if (s->hb == HB_ARMED && (uint32_t)(now_ms - s->hb_last_ms) >= s->hb_timeout_ms) {
        s->hb = HB_EXPIRED;
        ev |= SAFETY_EV_HB_EXPIRED;
    }
    if (s->bumped && (uint32_t)(now_ms - s->bump_since_ms) >= s->bump_reset_ms) {
        s->bumped = false;
        s->bump_mask = 0;
        ev |= SAFETY_EV_BUMP_RESET;
    }
    return ev;
}

bool safety_sonar_blocks(const safety_t *s, int16_t l, int16_t r)
{
    /* Stock rule: "forward" means both sides forward; turning stays allowed
     * so the robot can still steer away from a wall. */
    return s->sonar_valid && s->sonar_cm <= STOP_DISTANCE_CM && l > 0 && r > 0;
}

safety_verdict_t safety_check(const safety_t *s, int16_t l, int16_t r)
{
    /* Stopping is always allowed: it can never make things worse. */
    if (l == 0 && r == 0)
        return SAFE_ALLOW;
    if (s->hb == HB_EXPIRED)
        return SAFE_REFUSE_HEARTBEAT;
    if (s->bumped) {
        bool hit_front = (s->bump_mask & BUMP_FRONT) != 0;
        bool hit_back = (s->bump_mask & BUMP_BACK) != 0;
        bool away_from_front = l <= 0 && r <= 0; /* backward or pivot back */
        bool away_from_back = l >= 0 && r >= 0;
        /* An unknown ladder reading (or front and back at once) has no
         * safe direction: only stopping until the reset time. */
        bool ok = (hit_front && !hit_back && away_from_front) ||
                  (hit_back && !hit_front && away_from_back);
        if (!ok)
            return SAFE_REFUSE_BUMP;
    }
    if (safety_sonar_blocks(s, l, r))
        return SAFE_REFUSE_SONAR;
    return SAFE_ALLOW;
}
