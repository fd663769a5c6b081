/* The safety machine's transitions. */
#include "safety.h"
#include "sensors.h"
#include "tests.h"

START_TEST(heartbeat_off_at_boot)
{
    safety_t s;
    safety_init(&s, 750);
    ck_assert_int_eq(s.hb, HB_OFF);
    /* Stock behaviour: no watchdog until the host sends h. */
    ck_assert_uint_eq(safety_tick(&s, 1000000), 0);
    ck_assert_int_eq(safety_check(&s, 200, 200), SAFE_ALLOW);
}
END_TEST

START_TEST(heartbeat_expiry_and_rearm)
{
    safety_t s;
    safety_init(&s, 750);
    safety_heartbeat(&s, 250, 1000);
    ck_assert_int_eq(s.hb, HB_ARMED);
    ck_assert_uint_eq(safety_tick(&s, 1249), 0);
    ck_assert_int_eq(safety_check(&s, 100, 100), SAFE_ALLOW);
    /* Fed in time: stays armed. */
    safety_heartbeat(&s, 250, 1200);
    ck_assert_uint_eq(safety_tick(&s, 1449), 0);
    /* Silence: expires exactly once. */
    ck_assert_uint_eq(safety_tick(&s, 1450), SAFETY_EV_HB_EXPIRED);
    ck_assert_int_eq(s.hb, HB_EXPIRED);
    ck_assert_uint_eq(safety_tick(&s, 5000), 0);
    ck_assert_int_eq(safety_check(&s, 100, 100), SAFE_REFUSE_HEARTBEAT);
    ck_assert_int_eq(safety_check(&s, -100, 0), SAFE_REFUSE_HEARTBEAT);
    ck_assert_int_eq(safety_check(&s, 0, 0), SAFE_ALLOW);
    /* A new heartbeat re-arms. */
    safety_heartbeat(&s, 500, 6000);
    ck_assert_int_eq(s.hb, HB_ARMED);
    ck_assert_int_eq(safety_check(&s, 100, 100), SAFE_ALLOW);
    ck_assert_uint_eq(safety_tick(&s, 6499), 0);
    ck_assert_uint_eq(safety_tick(&s, 6500), SAFETY_EV_HB_EXPIRED);
}
END_TEST

START_TEST(heartbeat_millis_wrap)
{
    safety_t s;
    safety_init(&s, 750);
    safety_heartbeat(&s, 250, 0xFFFFFF80u);
    /* 0xFFFFFF80 + 250 = 0x7A after the wrap. */
    ck_assert_uint_eq(safety_tick(&s, 0xFFFFFFF0u), 0);
    ck_assert_uint_eq(safety_tick(&s, 0x00000079u), 0);
    ck_assert_uint_eq(safety_tick(&s, 0x0000007Au), SAFETY_EV_HB_EXPIRED);
}
END_TEST

START_TEST(sonar_stop)
{
    safety_t s;
    safety_init(&s, 750);
    /* No reading yet: nothing is blocked. */
    ck_assert(!safety_sonar_blocks(&s, 100, 100));
    safety_set_sonar(&s, 11);
    ck_assert_int_eq(safety_check(&s, 100, 100), SAFE_ALLOW);
    safety_set_sonar(&s, 10);
    ck_assert_int_eq(safety_check(&s, 100, 100), SAFE_REFUSE_SONAR);
    ck_assert_int_eq(safety_check(&s, 1, 1), SAFE_REFUSE_SONAR);
    /* Backing off and turning stay possible (stock rule). */
    ck_assert_int_eq(safety_check(&s, -100, -100), SAFE_ALLOW);
    ck_assert_int_eq(safety_check(&s, 100, -100), SAFE_ALLOW);
    ck_assert_int_eq(safety_check(&s, 100, 0), SAFE_ALLOW);
    safety_set_sonar(&s, 0);
    ck_assert_int_eq(safety_check(&s, 255, 255), SAFE_REFUSE_SONAR);
    safety_set_sonar(&s, 300);
    ck_assert_int_eq(safety_check(&s, 255, 255), SAFE_ALLOW);
}
END_TEST

START_TEST(bump_front_blocks_forward_until_reset)
{
    safety_t s;
    safety_init(&s, 750);
    ck_assert(safety_bump(&s, BUMP_LF, 100));
    ck_assert(s.bumped);
    /* Same event while bumped: not a new one. */
    ck_assert(!safety_bump(&s, BUMP_RF, 200));
    ck_assert_uint_eq(s.bump_mask, BUMP_LF);
    ck_assert_int_eq(safety_check(&s, 100, 100), SAFE_REFUSE_BUMP);
    ck_assert_int_eq(safety_check(&s, 100, -100), SAFE_REFUSE_BUMP);
    ck_assert_int_eq(safety_check(&s, 50, 0), SAFE_REFUSE_BUMP);
    ck_assert_int_eq(safety_check(&s, -100, -100), SAFE_ALLOW);
    ck_assert_int_eq(safety_check(&s, 0, -100), SAFE_ALLOW);
    ck_assert_int_eq(safety_check(&s, 0, 0), SAFE_ALLOW);
    ck_assert_uint_eq(safety_tick(&s, 849), 0);
    ck_assert_uint_eq(safety_tick(&s, 850), SAFETY_EV_BUMP_RESET);
    ck_assert(!s.bumped);
    ck_assert_int_eq(safety_check(&s, 100, 100), SAFE_ALLOW);
    ck_assert_uint_eq(safety_tick(&s, 2000), 0);
    /* A later bump is a new event. */
    ck_assert(safety_bump(&s, BUMP_CF, 3000));
}
END_TEST

START_TEST(bump_back_blocks_backward)
{
    safety_t s;
    safety_init(&s, 750);
    safety_set_bump_reset(&s, 100);
    ck_assert(safety_bump(&s, BUMP_LB | BUMP_RB, 0));
    ck_assert_int_eq(safety_check(&s, -100, -100), SAFE_REFUSE_BUMP);
    ck_assert_int_eq(safety_check(&s, -1, 5), SAFE_REFUSE_BUMP);
    ck_assert_int_eq(safety_check(&s, 100, 100), SAFE_ALLOW);
    ck_assert_uint_eq(safety_tick(&s, 100), SAFETY_EV_BUMP_RESET);
}
END_TEST

START_TEST(bump_unknown_blocks_everything)
{
    safety_t s;
    safety_init(&s, 750);
    ck_assert(safety_bump(&s, BUMP_UNKNOWN, 0));
    ck_assert_int_eq(safety_check(&s, -100, -100), SAFE_REFUSE_BUMP);
    ck_assert_int_eq(safety_check(&s, 100, 100), SAFE_REFUSE_BUMP);
    ck_assert_int_eq(safety_check(&s, 0, 0), SAFE_ALLOW);
}
END_TEST

START_TEST(priorities)
{
    safety_t s;
    safety_init(&s, 750);
    safety_heartbeat(&s, 100, 0);
    safety_tick(&s, 100);
    safety_bump(&s, BUMP_LF, 100);
    safety_set_sonar(&s, 5);
    /* Heartbeat loss is reported first: the host must re-arm before
     * anything else matters. */
    ck_assert_int_eq(safety_check(&s, -50, -50), SAFE_REFUSE_HEARTBEAT);
    safety_heartbeat(&s, 100, 150);
    ck_assert_int_eq(safety_check(&s, 50, 50), SAFE_REFUSE_BUMP);
    ck_assert_int_eq(safety_check(&s, -50, -50), SAFE_ALLOW);
    /* Both expire in one tick. */
    ck_assert_uint_eq(safety_tick(&s, 900), SAFETY_EV_HB_EXPIRED | SAFETY_EV_BUMP_RESET);
}
END_TEST

Suite *safety_suite(void)
{
    Suite *s = suite_create("safety");
    TCase *tc = tcase_create("core");
    tcase_add_test(tc, heartbeat_off_at_boot);
    tcase_add_test(tc, heartbeat_expiry_and_rearm);
    tcase_add_test(tc, heartbeat_millis_wrap);
    tcase_add_test(tc, sonar_stop);
    tcase_add_test(tc, bump_front_blocks_forward_until_reset);
    tcase_add_test(tc, bump_back_blocks_backward);
    tcase_add_test(tc, bump_unknown_blocks_everything);
    tcase_add_test(tc, priorities);
    suite_add_tcase(s, tc);
    return s;
}
