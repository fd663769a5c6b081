/* The whole core through its I/O interface, as the AVR main loop drives it. */
#include <stdio.h>
#include <string.h>

#include "robot.h"
#include "tests.h"

typedef struct {
    char tx[8192];
    size_t tx_len;
    size_t tx_limit; /* emulate a full UART buffer */
    motor_pwm_t left, right;
    int motor_calls;
    robot_lights_t lights;
    int pings;
} fake_t;

static fake_t fk;
static robot_t rb;
static uint32_t now;
static uint16_t raw_l, raw_r;

static bool f_write(void *ctx, const char *d, size_t n)
{
    fake_t *f = ctx;
    if (f->tx_len + n > f->tx_limit)
        return false;
    memcpy(f->tx + f->tx_len, d, n);
    f->tx_len += n;
    f->tx[f->tx_len] = '\0';
    return true;
}

static void f_motors(void *ctx, motor_pwm_t l, motor_pwm_t r)
{
    fake_t *f = ctx;
    f->left = l;
    f->right = r;
    f->motor_calls++;
}

static void f_lights(void *ctx, const robot_lights_t *l)
{
    ((fake_t *)ctx)->lights = *l;
}

static void f_ping(void *ctx)
{
    ((fake_t *)ctx)->pings++;
}

static const robot_io_t fio = {&fk, f_write, f_motors, f_lights, f_ping};

static void boot(void)
{
    memset(&fk, 0, sizeof fk);
    fk.tx_limit = sizeof fk.tx - 1;
    now = 1000;
    raw_l = raw_r = 0;
    robot_init(&rb, &fio, now, raw_l, raw_r);
}

static void clear_tx(void)
{
    fk.tx_len = 0;
    fk.tx[0] = '\0';
}

static void send_str(const char *s)
{
    for (; *s; s++)
        robot_rx(&rb, (uint8_t)*s, now);
}

/* Advance time in 1 ms steps, like the main loop. */
static void run_ms(uint32_t ms)
{
    for (uint32_t i = 0; i < ms; i++) {
        now++;
        robot_on_pulses(&rb, raw_l, raw_r);
        robot_tick(&rb, now);
    }
}

/* Run until the core fires the sonar, then answer with an echo. */
static void echo_next(uint32_t echo_us)
{
    int pings = fk.pings;
    for (int i = 0; i < 1000 && fk.pings == pings; i++)
        run_ms(1);
    ck_assert_int_gt(fk.pings, pings);
    robot_on_sonar_echo(&rb, echo_us, now);
}

/* Run for ms, answering every ping with the same echo. */
static void run_ms_echo(uint32_t ms, uint32_t echo_us)
{
    for (uint32_t i = 0; i < ms; i++) {
        int pings = fk.pings;
        run_ms(1);
        if (fk.pings != pings)
            robot_on_sonar_echo(&rb, echo_us, now);
    }
}

static int16_t drive(motor_pwm_t p)
{
    return (int16_t)(p.pin2 - p.pin1);
}

static bool braking(motor_pwm_t p)
{
    return p.pin1 == 255 && p.pin2 == 255;
}

START_TEST(boot_sends_ready_and_stops)
{
    boot();
    ck_assert_str_eq(fk.tx, "r\r\n");
    ck_assert_int_eq(fk.motor_calls, 1);
    ck_assert_int_eq(drive(fk.left), 0);
    ck_assert(!braking(fk.left)); /* stock default: coast */
}
END_TEST

START_TEST(features_answer)
{
    boot();
    clear_tx();
    send_str("f\n");
    ck_assert_str_eq(fk.tx, "fRTR_TT:v:i:s:b:wf:wb:lf:lb:ls:t:u:e:m:\r\n");
}
END_TEST

START_TEST(control_moves_pwm)
{
    boot();
    send_str("c120,-80\n");
    ck_assert_uint_eq(fk.left.pin2, 120);
    ck_assert_uint_eq(fk.left.pin1, 0);
    ck_assert_uint_eq(fk.right.pin1, 80);
    ck_assert_uint_eq(fk.right.pin2, 0);
    send_str("c0,0\n");
    ck_assert_int_eq(drive(fk.left), 0);
    ck_assert(!braking(fk.left));
    send_str("m1\nc0,0\n");
    ck_assert(braking(fk.left));
    ck_assert(braking(fk.right));
    send_str("m0\n");
    ck_assert(!braking(fk.left));
}
END_TEST

START_TEST(malformed_lines_have_no_side_effects)
{
    const char *bad[] = {
        "x100,100\n", "c100\n", "c100,100,100\n", "c300,0\n", "c-256,0\n", "h0\n", "h\n",
        "i2,0\n", "l256,1\n", "s-1\n", "v70000\n", "w1.5\n", "bx\n", "nq,1\n", "f5\n", "m7\n",
        "c100,100 \n", "\x80\xff\n",
        "c255,255555555555555555555555555555555555555555555555555\n",
    };
    boot();
    send_str("c50,50\n");
    run_ms(5);
    robot_t before = rb;
    fake_t fbefore = fk;
    clear_tx();
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++)
        send_str(bad[i]);
    /* A line with no newline does nothing either. */
    send_str("c-100,-100");
    ck_assert_uint_eq(fk.tx_len, 0);
    ck_assert_int_eq(fk.motor_calls, fbefore.motor_calls);
    ck_assert_int_eq(drive(fk.left), 50);
    ck_assert_int_eq(rb.cmd[0], before.cmd[0]);
    ck_assert_uint_eq(rb.wheel_ms, before.wheel_ms);
    ck_assert_uint_eq(rb.sonar_ms, before.sonar_ms);
    ck_assert_uint_eq(rb.voltage_ms, before.voltage_ms);
    ck_assert_uint_eq(rb.safety.bump_reset_ms, before.safety.bump_reset_ms);
    ck_assert_int_eq(rb.safety.hb, before.safety.hb);
    ck_assert_int_eq(rb.zero_mode, before.zero_mode);
    ck_assert_uint_eq(rb.light_front, before.light_front);
    ck_assert(!rb.ind_l && !rb.led_y);
    ck_assert_uint_eq(rb.reader.rejected, sizeof bad / sizeof bad[0]);
    /* ...and the robot keeps working: the dangling "c-100,-100" is stale
     * by the time the next line comes. */
    run_ms(LINE_STALE_MS + 1);
    send_str("c-30,40\n");
    ck_assert_int_eq(drive(fk.left), -30);
    ck_assert_int_eq(drive(fk.right), 40);
}
END_TEST

START_TEST(heartbeat_expiry_stops_motors)
{
    boot();
    send_str("h250\nc100,100\n");
    ck_assert_int_eq(drive(fk.left), 100);
    /* The host feeds it every 200 ms: keeps running. */
    for (int i = 0; i < 5; i++) {
        run_ms(200);
        send_str("h250\n");
    }
    ck_assert_int_eq(drive(fk.left), 100);
    clear_tx();
    run_ms(249);
    ck_assert_int_eq(drive(fk.left), 100);
    run_ms(1);
    ck_assert_int_eq(drive(fk.left), 0);
    ck_assert_int_eq(drive(fk.right), 0);
    ck_assert_ptr_nonnull(strstr(fk.tx, "ehb\r\n"));
    /* Commands are refused until the next heartbeat. */
    send_str("c100,100\n");
    ck_assert_int_eq(drive(fk.left), 0);
    send_str("h250\nc100,100\n");
    ck_assert_int_eq(drive(fk.left), 100);
}
END_TEST

static void bump(uint16_t raw, int samples)
{
    for (int i = 0; i < samples; i++) {
        robot_on_bumper_adc(&rb, raw, now);
        run_ms(1);
    }
}

START_TEST(bump_brakes_reports_and_blocks)
{
    boot();
    send_str("c150,150\n");
    clear_tx();
    /* One noisy sample is not a bump. */
    bump(825, 1);
    bump(0, 1);
    ck_assert_int_eq(drive(fk.left), 150);
    bump(825, BUMPER_SAMPLES);
    ck_assert_ptr_nonnull(strstr(fk.tx, "blf\r\n"));
    ck_assert(braking(fk.left));
    ck_assert(braking(fk.right));
    /* Both indicators blink during the bump. */
    ck_assert(fk.lights.left_rear && fk.lights.right_rear);
    bump(0, 1);
    /* Toward the obstacle: refused (and still braking). */
    send_str("c100,100\n");
    ck_assert(braking(fk.left));
    /* Away from it: allowed. */
    send_str("c-100,-100\n");
    ck_assert_int_eq(drive(fk.left), -100);
    /* Stopping during the bump brakes. */
    send_str("c0,0\n");
    ck_assert(braking(fk.left));
    clear_tx();
    /* DEFAULT_BUMPER_MS after the bump, forward works again. */
    run_ms(DEFAULT_BUMPER_MS);
    ck_assert_ptr_nonnull(strstr(fk.tx, "ebr\r\n"));
    send_str("c100,100\n");
    ck_assert_int_eq(drive(fk.left), 100);
}
END_TEST

START_TEST(bump_reset_time_is_configurable)
{
    boot();
    send_str("b100\n");
    bump(607, BUMPER_SAMPLES); /* lb */
    bump(0, 1);
    send_str("c-100,-100\n");
    ck_assert(braking(fk.left));
    send_str("c100,100\n");
    ck_assert_int_eq(drive(fk.left), 100);
    run_ms(100);
    send_str("c-100,-100\n");
    ck_assert_int_eq(drive(fk.left), -100);
}
END_TEST

START_TEST(sonar_refuses_forward)
{
    boot();
    echo_next(580); /* 9 cm */
    clear_tx();
    send_str("c100,100\n");
    ck_assert_int_eq(drive(fk.left), 0);
    ck_assert_ptr_nonnull(strstr(fk.tx, "eso\r\n"));
    /* Repeated refusals are reported once. */
    clear_tx();
    send_str("c100,100\n");
    ck_assert_ptr_null(strstr(fk.tx, "eso"));
    send_str("c-100,-100\n");
    ck_assert_int_eq(drive(fk.left), -100);
    send_str("c100,-100\n");
    ck_assert_int_eq(drive(fk.left), 100);
    /* Exactly 10 cm still stops; 11 cm does not. */
    echo_next(584);
    ck_assert_uint_eq(rb.sonar_cm, 10);
    send_str("c100,100\n");
    ck_assert_int_eq(drive(fk.left), 0);
    echo_next(650);
    ck_assert_uint_eq(rb.sonar_cm, 11);
    send_str("c100,100\n");
    ck_assert_int_eq(drive(fk.left), 100);
    /* No echo at all reads as 300 cm: free to go. */
    run_ms(SONAR_PING_MS + SONAR_TIMEOUT_MS + 1);
    ck_assert_uint_eq(rb.sonar_cm, 300);
    send_str("c100,100\n");
    ck_assert_int_eq(drive(fk.left), 100);
    /* An obstacle appearing while driving forward stops the robot. */
    clear_tx();
    echo_next(300);
    run_ms(1);
    ck_assert_int_eq(drive(fk.left), 0);
    ck_assert_ptr_nonnull(strstr(fk.tx, "eso\r\n"));
}
END_TEST

START_TEST(sonar_reports)
{
    boot();
    send_str("s100\n");
    clear_tx();
    run_ms_echo(100, 2915);
    ck_assert_str_eq(fk.tx, "s49\r\n");
    /* An echo that was not asked for is ignored. */
    robot_on_sonar_echo(&rb, 100, now);
    ck_assert_uint_eq(rb.sonar_cm, 49);
    /* No echo within the timeout reads as 300 (stock). */
    clear_tx();
    run_ms(200);
    ck_assert_str_eq(fk.tx, "s300\r\ns300\r\n");
    /* s0 turns the reports off, but measuring (for the stop) goes on. */
    send_str("s0\n");
    clear_tx();
    int pings = fk.pings;
    run_ms(2000);
    ck_assert_ptr_null(strchr(fk.tx, 's'));
    ck_assert_int_ge(fk.pings - pings, 2000 / (SONAR_PING_MS + SONAR_TIMEOUT_MS));
}
END_TEST

START_TEST(wheel_reports_follow_pulses)
{
    boot();
    send_str("s0\nw500\nc100,-100\n");
    clear_tx();
    /* 40 pulses per side in 500 ms = 1 rev (2 sensors x 20) per 250 ms
     * = 120 rpm. */
    for (int i = 0; i < 500; i++) {
        if (i % 25 == 0) {
            raw_l = (uint16_t)(raw_l + 2);
            raw_r = (uint16_t)(raw_r + 2);
        }
        run_ms(1);
    }
    ck_assert_str_eq(fk.tx, "w120.00,-120.00\r\nt40,-40\r\n");
}
END_TEST

START_TEST(wheel_rpm_exact)
{
    boot();
    send_str("s0\nw1000\nc100,-100\n");
    clear_tx();
    raw_l = (uint16_t)(raw_l + 80);
    raw_r = (uint16_t)(raw_r + 40);
    run_ms(1000);
    ck_assert_str_eq(fk.tx, "w120.00,-60.00\r\nt80,-40\r\n");
    clear_tx();
    run_ms(1000);
    ck_assert_str_eq(fk.tx, "w0.00,0.00\r\nt80,-40\r\n");
    send_str("w0\n");
    clear_tx();
    run_ms(3000);
    ck_assert_ptr_null(strchr(fk.tx, 'w'));
    /* Tiny intervals are raised to REPORT_MIN_MS. */
    send_str("w1\n");
    clear_tx();
    run_ms(REPORT_MIN_MS * 10);
    int n = 0;
    for (char *p = fk.tx; (p = strchr(p, 'w')); p++)
        n++;
    ck_assert_int_eq(n, 10);
}
END_TEST

START_TEST(voltage_reports_and_low_battery)
{
    boot();
    clear_tx();
    send_str("v200\n");
    ck_assert_str_eq(fk.tx, "vmin:2.50\r\nvlow:9.00\r\nvmax:12.60\r\n");
    for (int i = 0; i < VOLTAGE_SAMPLES; i++)
        robot_on_battery_adc(&rb, 614);
    clear_tx();
    run_ms(200);
    ck_assert_str_eq(fk.tx, "v12.00\r\n");
    clear_tx();
    for (int i = 0; i < VOLTAGE_SAMPLES; i++)
        robot_on_battery_adc(&rb, 440);
    ck_assert_str_eq(fk.tx, "u1\r\n");
    clear_tx();
    run_ms(200);
    ck_assert_str_eq(fk.tx, "v8.60\r\nu1\r\n");
    clear_tx();
    for (int i = 0; i < VOLTAGE_SAMPLES; i++)
        robot_on_battery_adc(&rb, 614);
    ck_assert_str_eq(fk.tx, "u0\r\n");
}
END_TEST

START_TEST(lights_and_indicators)
{
    boot();
    send_str("l200,1\nny,1\nnb,1\n");
    ck_assert_uint_eq(fk.lights.front, 200);
    ck_assert(fk.lights.left_rear && fk.lights.right_rear);
    ck_assert(fk.lights.y && !fk.lights.g && fk.lights.b);
    send_str("l0,0\ni1,0\nny,0\n");
    ck_assert(!fk.lights.y);
    bool seen_on = false, seen_off = false;
    for (int i = 0; i < 4; i++) {
        run_ms(INDICATOR_MS);
        seen_on |= fk.lights.left_rear;
        seen_off |= !fk.lights.left_rear;
        ck_assert(!fk.lights.right_rear);
    }
    ck_assert(seen_on && seen_off);
}
END_TEST

START_TEST(full_tx_drops_whole_lines)
{
    boot();
    clear_tx();
    fk.tx_limit = 5;
    send_str("f\n");
    ck_assert_uint_eq(fk.tx_len, 0);
    ck_assert_uint_eq(rb.tx_dropped, 1);
    fk.tx_limit = sizeof fk.tx - 1;
    send_str("f\n");
    ck_assert_uint_gt(fk.tx_len, 5);
}
END_TEST

START_TEST(millis_wrap)
{
    memset(&fk, 0, sizeof fk);
    fk.tx_limit = sizeof fk.tx - 1;
    now = 0xFFFFFF00u;
    robot_init(&rb, &fio, now, 0, 0);
    send_str("h250\nw100\nc10,10\n");
    for (int i = 0; i < 4; i++) {
        run_ms(100);
        send_str("h250\n");
    }
    ck_assert_int_eq(drive(fk.left), 10); /* survived the wrap */
    clear_tx();
    run_ms(300);
    ck_assert_int_eq(drive(fk.left), 0);
    ck_assert_ptr_nonnull(strstr(fk.tx, "w0.00,0.00"));
}
END_TEST

START_TEST(bump_unknown_code_only_allows_stopping)
{
    boot();
    bump(700, BUMPER_SAMPLES);
    ck_assert_ptr_nonnull(strstr(fk.tx, "b??\r\n"));
    send_str("c-100,-100\n");
    ck_assert(braking(fk.left));
    send_str("c100,100\n");
    ck_assert(braking(fk.left));
    send_str("c0,0\n");
    ck_assert(braking(fk.left));
}
END_TEST

START_TEST(bump_held_past_reset_is_a_new_bump)
{
    boot();
    send_str("b50\n");
    clear_tx();
    bump(825, 60); /* pressed for 60 ms */
    ck_assert_ptr_nonnull(strstr(fk.tx, "blf\r\nebr\r\nblf\r\n"));
    ck_assert(braking(fk.left));
}
END_TEST

START_TEST(indicators_restored_after_bump)
{
    boot();
    send_str("b600\n");
    bump(561, BUMPER_SAMPLES); /* rb */
    bump(0, 1);
    bool l_on = false, l_off = false;
    for (int i = 0; i < 500; i++) {
        run_ms(1);
        l_on |= fk.lights.left_rear;
        l_off |= !fk.lights.left_rear;
        ck_assert(fk.lights.left_rear == fk.lights.right_rear);
    }
    ck_assert(l_on && l_off); /* both blink together during the bump */
    run_ms(200);
    ck_assert(!rb.safety.bumped);
    ck_assert(!fk.lights.left_rear && !fk.lights.right_rear);
    run_ms(INDICATOR_MS * 2);
    ck_assert(!fk.lights.left_rear && !fk.lights.right_rear);
}
END_TEST

Suite *robot_suite(void)
{
    Suite *s = suite_create("robot");
    TCase *tc = tcase_create("core");
    tcase_add_test(tc, boot_sends_ready_and_stops);
    tcase_add_test(tc, features_answer);
    tcase_add_test(tc, control_moves_pwm);
    tcase_add_test(tc, malformed_lines_have_no_side_effects);
    tcase_add_test(tc, heartbeat_expiry_stops_motors);
    tcase_add_test(tc, bump_brakes_reports_and_blocks);
    tcase_add_test(tc, bump_reset_time_is_configurable);
    tcase_add_test(tc, bump_unknown_code_only_allows_stopping);
    tcase_add_test(tc, bump_held_past_reset_is_a_new_bump);
    tcase_add_test(tc, indicators_restored_after_bump);
    tcase_add_test(tc, sonar_refuses_forward);
    tcase_add_test(tc, sonar_reports);
    tcase_add_test(tc, wheel_reports_follow_pulses);
    tcase_add_test(tc, wheel_rpm_exact);
    tcase_add_test(tc, voltage_reports_and_low_battery);
    tcase_add_test(tc, lights_and_indicators);
    tcase_add_test(tc, full_tx_drops_whole_lines);
    tcase_add_test(tc, millis_wrap);
    suite_add_tcase(s, tc);
    return s;
}
