/* motor, odometry and sensor conversions */
#include "motor.h"
#include "odometry.h"
#include "sensors.h"
#include "tests.h"

START_TEST(motor_mapping)
{
    motor_pwm_t p = motor_pwm(100, ZERO_COAST);
    ck_assert_uint_eq(p.pin1, 0);
    ck_assert_uint_eq(p.pin2, 100);
    p = motor_pwm(-255, ZERO_COAST);
    ck_assert_uint_eq(p.pin1, 255);
    ck_assert_uint_eq(p.pin2, 0);
    p = motor_pwm(0, ZERO_COAST);
    ck_assert_uint_eq(p.pin1, 0);
    ck_assert_uint_eq(p.pin2, 0);
    p = motor_pwm(0, ZERO_BRAKE);
    ck_assert_uint_eq(p.pin1, 255);
    ck_assert_uint_eq(p.pin2, 255);
    p = motor_pwm(1000, ZERO_COAST); /* clamped */
    ck_assert_uint_eq(p.pin2, 255);
    p = motor_pwm(-1000, ZERO_BRAKE);
    ck_assert_uint_eq(p.pin1, 255);
    ck_assert_uint_eq(p.pin2, 0);
    ck_assert(motor_pwm_equal(motor_brake(), motor_pwm(0, ZERO_BRAKE)));
    ck_assert(!motor_pwm_equal(motor_brake(), motor_pwm(0, ZERO_COAST)));
}
END_TEST

START_TEST(odom_rpm)
{
    /* 40 ticks (2 sensors x 20 per rev) in 1 s = 1 rev/s = 60 rpm. */
    ck_assert_int_eq(odom_rpm_x100(40, 1000, 2), 6000);
    ck_assert_int_eq(odom_rpm_x100(-40, 1000, 2), -6000);
    ck_assert_int_eq(odom_rpm_x100(1, 1000, 2), 150);
    ck_assert_int_eq(odom_rpm_x100(20, 500, 1), 12000);
    ck_assert_int_eq(odom_rpm_x100(0, 1000, 2), 0);
    ck_assert_int_eq(odom_rpm_x100(10, 0, 2), 0); /* no division by zero */
    ck_assert_int_eq(odom_rpm_x100(1, 3, 2), 50000); /* 1/40 rev in 3 ms */
    ck_assert_int_eq(odom_rpm_x100(2147483647, 1, 1), 2147483647); /* saturates */
}
END_TEST

START_TEST(odom_signed_ticks)
{
    odometry_t o;
    int32_t l, r;
    /* The HAL's counters only count up and wrap at 16 bits. */
    odom_init(&o, 65530, 100);
    odom_set_direction(&o, 100, -100);
    odom_update(&o, 4, 110);
    ck_assert_int_eq(o.ticks[0], 10);
    ck_assert_int_eq(o.ticks[1], -10);
    /* A zero command keeps the last direction (the wheel coasts on). */
    odom_set_direction(&o, 0, 0);
    odom_update(&o, 6, 112);
    ck_assert_int_eq(o.ticks[0], 12);
    ck_assert_int_eq(o.ticks[1], -12);
    /* Reversing flips the sign of new ticks only. */
    odom_set_direction(&o, -1, 1);
    odom_update(&o, 10, 115);
    ck_assert_int_eq(o.ticks[0], 8);
    ck_assert_int_eq(o.ticks[1], -9);
    odom_take_rpm(&o, 1000, &l, &r);
    ck_assert_int_eq(l, odom_rpm_x100(8, 1000, 2));
    ck_assert_int_eq(r, odom_rpm_x100(-9, 1000, 2));
    ck_assert_int_eq(o.window[0], 0);
    ck_assert_int_eq(o.window[1], 0);
    /* The cumulative count is not reset by a report. */
    ck_assert_int_eq(o.ticks[0], 8);
}
END_TEST

START_TEST(odom_tick_wrap)
{
    odometry_t o;
    odom_init(&o, 0, 0);
    o.ticks[0] = 2147483647;
    odom_update(&o, 1, 0);
    ck_assert_int_eq(o.ticks[0], -2147483647 - 1);
}
END_TEST

START_TEST(battery_average_and_low)
{
    battery_t b;
    battery_init(&b);
    ck_assert_int_eq(battery_cv(&b), 0);
    ck_assert_int_eq(battery_raw_to_cv(1023), 2000);
    ck_assert_int_eq(battery_raw_to_cv(0), 0);
    /* 12 V -> 3 V at the pin -> 613.8 counts. */
    for (int i = 0; i < VOLTAGE_SAMPLES; i++)
        ck_assert(!battery_add(&b, 614));
    ck_assert_int_eq(battery_cv(&b), 1200);
    ck_assert(!b.low);
    /* Drop to 8.8 V: low is raised once, after the average follows. */
    int changes = 0;
    for (int i = 0; i < VOLTAGE_SAMPLES; i++)
        changes += battery_add(&b, 450);
    ck_assert_int_eq(changes, 1);
    ck_assert(b.low);
    /* 9.05 V is inside the hysteresis: still low. */
    for (int i = 0; i < VOLTAGE_SAMPLES; i++)
        ck_assert(!battery_add(&b, 463));
    ck_assert(b.low);
    /* 9.5 V: recovered. */
    changes = 0;
    for (int i = 0; i < VOLTAGE_SAMPLES; i++)
        changes += battery_add(&b, 486);
    ck_assert_int_eq(changes, 1);
    ck_assert(!b.low);
    /* No battery (USB power, ~0 V) is not "low". */
    for (int i = 0; i < VOLTAGE_SAMPLES; i++)
        battery_add(&b, 5);
    ck_assert(!b.low);
    /* Out-of-range raw values are clamped. */
    battery_init(&b);
    battery_add(&b, 65535);
    ck_assert_int_eq(battery_cv(&b), 2000);
}
END_TEST

START_TEST(bumper_ladder)
{
    const char *codes[] = {"af", "bf", "cf", "lf", "rf", "bb", "lb", "rb"};
    const uint8_t masks[] = {BUMP_LF | BUMP_RF | BUMP_CF, BUMP_LF | BUMP_RF, BUMP_CF, BUMP_LF,
                             BUMP_RF, BUMP_LB | BUMP_RB, BUMP_LB, BUMP_RB};
    for (int i = 0; i < 8; i++) {
        uint16_t raw = bumper_raw_for_code(codes[i]);
        ck_assert_uint_gt(raw, BUMPER_NOISE);
        for (int d = -BUMPER_EPS; d <= BUMPER_EPS; d += BUMPER_EPS) {
            bump_step_t s = bumper_classify((uint16_t)(raw + d));
            ck_assert_str_eq(s.code, codes[i]);
            ck_assert_uint_eq(s.mask, masks[i]);
        }
    }
    ck_assert_ptr_null(bumper_classify(0).code);
    ck_assert_ptr_null(bumper_classify(BUMPER_NOISE).code);
    ck_assert_str_eq(bumper_classify(700).code, "??");
    ck_assert_uint_eq(bumper_classify(700).mask, BUMP_UNKNOWN);
    ck_assert_uint_eq(bumper_raw_for_code("xx"), 0);
}
END_TEST

START_TEST(sonar_conversion)
{
    ck_assert_uint_eq(sonar_us_to_cm(0), 0);
    ck_assert_uint_eq(sonar_us_to_cm(583), 9);   /* 9.998 cm */
    ck_assert_uint_eq(sonar_us_to_cm(584), 10);
    ck_assert_uint_eq(sonar_us_to_cm(2915), 49);
    ck_assert_uint_eq(sonar_us_to_cm(17493), 300);
    ck_assert_uint_eq(sonar_us_to_cm(100000), 300); /* clamped */
    ck_assert_uint_eq(sonar_us_to_cm(0xFFFFFFFFu), 300);
}
END_TEST

Suite *motor_suite(void)
{
    Suite *s = suite_create("motor");
    TCase *tc = tcase_create("core");
    tcase_add_test(tc, motor_mapping);
    suite_add_tcase(s, tc);
    return s;
}

Suite *odometry_suite(void)
{
    Suite *s = suite_create("odometry");
    TCase *tc = tcase_create("core");
    tcase_add_test(tc, odom_rpm);
    tcase_add_test(tc, odom_signed_ticks);
    tcase_add_test(tc, odom_tick_wrap);
    suite_add_tcase(s, tc);
    return s;
}

Suite *sensors_suite(void)
{
    Suite *s = suite_create("sensors");
    TCase *tc = tcase_create("core");
    tcase_add_test(tc, battery_average_and_low);
    tcase_add_test(tc, bumper_ladder);
    tcase_add_test(tc, sonar_conversion);
    suite_add_tcase(s, tc);
    return s;
}
