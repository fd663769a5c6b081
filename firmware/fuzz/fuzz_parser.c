/*
 * libFuzzer target for the serial protocol and the robot core.
 *
 * Three things per input:
 *  1. proto_parse_line() on the raw bytes (any length, any content);
 *  2. every accepted line must survive a format -> parse round trip;
 *  3. the bytes drive a whole robot_t through robot_rx(), interleaved with
 *     sensor events taken from escape bytes, while safety invariants are
 *     checked after every step (abort() = a finding).
 * Build and run: make fuzz (FUZZ_SECONDS=60 by default).
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "protocol.h"
#include "robot.h"

static size_t out_bytes;
static motor_pwm_t out_l, out_r;

static bool f_write(void *ctx, const char *d, size_t n)
{
    (void)ctx;
    /* Every line the robot writes is one whole, terminated line. */
    if (n < 3 || n > PROTO_OUT_MAX || d[n - 2] != '\r' || d[n - 1] != '\n')
        abort();
    for (size_t i = 0; i + 2 < n; i++)
        if (d[i] < 0x20 || d[i] > 0x7e)
            abort();
    out_bytes += n;
    return (out_bytes & 0x3ff) != 0x3ff; /* now and then: "TX full" */
}

static void f_motors(void *ctx, motor_pwm_t l, motor_pwm_t r)
{
    (void)ctx;
    out_l = l;
    out_r = r;
}

static void f_lights(void *ctx, const robot_lights_t *l)
{
    (void)ctx;
    (void)l;
}

static void f_ping(void *ctx)
{
    (void)ctx;
}

static void check_invariants(const robot_t *r)
{
    int16_t l = r->cmd[0], rr = r->cmd[1];
    if (l < -255 || l > 255 || rr < -255 || rr > 255)
        abort();
    /* What the motors get is what the core decided. */
    if (!motor_pwm_equal(out_l, r->pwm[0]) || !motor_pwm_equal(out_r, r->pwm[1]))
        abort();
    if (r->safety.hb == HB_EXPIRED && (l || rr))
        abort();
    if (safety_sonar_blocks(&r->safety, l, rr))
        abort();
    if (r->safety.bumped && (l || rr) && safety_check(&r->safety, l, rr) != SAFE_ALLOW)
        abort();
    if (r->reader.len > LINE_MAX_LEN + 1)
        abort();
}

static void round_trip(const uint8_t *data, size_t size)
{
    msg_t m, back;
    char buf[64];
    if (proto_parse_line((const char *)data, size, &m) != PARSE_OK)
        return;
    size_t n = proto_format_command(&m, buf, sizeof buf);
    if (n == 0 || proto_parse_line(buf, n - 1, &back) != PARSE_OK)
        abort();
    if (back.type != m.type || back.a != m.a || back.b != m.b ||
        (m.type == MSG_NOTIFY && back.led != m.led))
        abort();
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static robot_t robot;
    static const robot_io_t io = {0, f_write, f_motors, f_lights, f_ping};
    uint32_t now = 0xFFFFF000u; /* cross the millis() wrap within the run */
    uint16_t raw_l = 0, raw_r = 0;

    round_trip(data, size);

    out_bytes = 0;
    robot_init(&robot, &io, now, raw_l, raw_r);
    for (size_t i = 0; i < size; i++) {
        uint8_t c = data[i];
        uint16_t arg = 0;
        if (c >= 0xF8 && i + 2 < size) {
            arg = (uint16_t)(data[i + 1] | (data[i + 2] << 8));
            i += 2;
        }
        switch (c >= 0xF8 && arg ? c : 0) {
        case 0xF8: now += arg; break;                            /* time passes */
        case 0xF9: robot_on_bumper_adc(&robot, arg, now); break;
        case 0xFA: robot_on_battery_adc(&robot, arg); break;
        case 0xFB: robot_on_sonar_echo(&robot, arg, now); break;
        case 0xFC: raw_l = (uint16_t)(raw_l + (arg & 0xff)); raw_r = (uint16_t)(raw_r + (arg >> 8)); break;
        default: robot_rx(&robot, c, now); break;
        }
        now += 1;
        robot_on_pulses(&robot, raw_l, raw_r);
        robot_tick(&robot, now);
        check_invariants(&robot);
    }
    return 0;
}
