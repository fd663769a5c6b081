#include "robot.h"

#include <string.h>

#include "config.h"

/* ------------------------------------------------------------- output */

static void send(robot_t *r, const char *buf, size_t len)
{
    if (len == 0 || !r->io.write(r->io.ctx, buf, len))
        r->tx_dropped++;
}

static void send_event(robot_t *r, const char *code)
{
    char buf[PROTO_OUT_MAX];
    send(r, buf, proto_fmt_event(buf, sizeof buf, code));
}

static void apply_outputs(robot_t *r)
{
    motor_pwm_t p[2];
    for (int i = 0; i < 2; i++) {
        /* While bumped and stationary, brake (stock emergency_stop) rather
         * than coast, so the robot does not roll back into the obstacle. */
        if (r->cmd[i] == 0 && r->safety.bumped)
            p[i] = motor_brake();
        else
            p[i] = motor_pwm(r->cmd[i], r->zero_mode);
    }
    if (!r->pwm_sent || !motor_pwm_equal(p[0], r->pwm[0]) || !motor_pwm_equal(p[1], r->pwm[1])) {
        r->pwm[0] = p[0];
        r->pwm[1] = p[1];
        r->pwm_sent = true;
        r->io.motors(r->io.ctx, p[0], p[1]);
    }

    robot_lights_t l;
    bool bumped = r->safety.bumped;
    bool ind_l = r->ind_l || bumped, ind_r = r->ind_r || bumped;
    l.front = r->light_front;
    /* The indicator and back-LED share a pin (RTR_TT): blinking wins. */
    l.left_rear = ind_l ? r->blink_on : r->light_back > 0;
    l.right_rear = ind_r ? r->blink_on : r->light_back > 0;
    l.y = r->led_y;
    l.g = r->led_g;
    l.b = r->led_b;
    if (!r->lights_sent || memcmp(&l, &r->lights, sizeof l) != 0) {
        r->lights = l;
        r->lights_sent = true;
        r->io.lights(r->io.ctx, &l);
    }
}

static void set_command(robot_t *r, int16_t l, int16_t rr)
{
    r->cmd[0] = l;
    r->cmd[1] = rr;
    odom_set_direction(&r->odom, l, rr);
}

/* ------------------------------------------------------------- input */

void robot_init(robot_t *r, const robot_io_t *io, uint32_t now_ms, uint16_t raw_l, uint16_t raw_r)
{
    char buf[PROTO_OUT_MAX];
    memset(r, 0, sizeof *r);
    r->io = *io;
    line_reader_init(&r->reader);
    safety_init(&r->safety, DEFAULT_BUMPER_MS);
    odom_init(&r->odom, raw_l, raw_r);
    battery_init(&r->battery);
    r->zero_mode = ZERO_COAST; /* stock coast_mode = 1 */
    r->sonar_ms = DEFAULT_SONAR_MS;
    r->voltage_ms = DEFAULT_VOLTAGE_MS;
    r->wheel_ms = DEFAULT_WHEEL_MS;
    r->t_sonar = r->t_voltage = r->t_wheel = r->t_indicator = now_ms;
    r->t_ping = now_ms - SONAR_PING_MS; /* first ping right away */
    r->sonar_cm = SONAR_MAX_CM;
    send(r, buf, proto_fmt_ready(buf, sizeof buf));
    apply_outputs(r);
}

static uint32_t report_interval(int32_t ms)
{
    if (ms <= 0)
        return 0;
    return (uint32_t)ms < REPORT_MIN_MS ? REPORT_MIN_MS : (uint32_t)ms;
}

void robot_handle(robot_t *r, const msg_t *m, uint32_t now_ms)
{
    char buf[PROTO_OUT_MAX];
    switch (m->type) {
    case MSG_CONTROL: {
        int16_t l = (int16_t)m->a, rr = (int16_t)m->b;
        safety_verdict_t v = safety_check(&r->safety, l, rr);
        if (v == SAFE_ALLOW) {
            set_command(r, l, rr);
            if (!safety_sonar_blocks(&r->safety, 1, 1))
                r->sonar_refusing = false;
        } else {
            /* Refused means "stop", not "keep the previous command". */
            set_command(r, 0, 0);
            if (v == SAFE_REFUSE_SONAR && !r->sonar_refusing) {
                r->sonar_refusing = true;
                send_event(r, "so");
            }
        }
        break;
    }
    case MSG_HEARTBEAT:
        safety_heartbeat(&r->safety, (uint32_t)m->a, now_ms);
        break;
    case MSG_INDICATOR:
        r->ind_l = m->a != 0;
        r->ind_r = m->b != 0;
        break;
    case MSG_LIGHT:
        r->light_front = (uint8_t)m->a;
        r->light_back = (uint8_t)m->b;
        break;
    case MSG_SONAR_MS:
        r->sonar_ms = report_interval(m->a);
        r->t_sonar = now_ms;
        break;
    case MSG_VOLTAGE_MS:
        r->voltage_ms = report_interval(m->a);
        r->t_voltage = now_ms;
        /* Stock answers with the battery limits so the host can scale. */
        send(r, buf, proto_fmt_voltage_limit(buf, sizeof buf, "min", VOLTAGE_MIN_CV));
        send(r, buf, proto_fmt_voltage_limit(buf, sizeof buf, "low", VOLTAGE_LOW_CV));
        send(r, buf, proto_fmt_voltage_limit(buf, sizeof buf, "max", VOLTAGE_MAX_CV));
        break;
    case MSG_WHEEL_MS:
        r->wheel_ms = report_interval(m->a);
        r->t_wheel = now_ms;
        r->odom.window[0] = r->odom.window[1] = 0;
        break;
    case MSG_BUMPER_MS:
        safety_set_bump_reset(&r->safety, (uint32_t)m->a);
        break;
    case MSG_NOTIFY:
        if (m->led == 'y')
            r->led_y = m->a != 0;
        else if (m->led == 'g')
            r->led_g = m->a != 0;
        else
            r->led_b = m->a != 0;
        break;
    case MSG_FEATURES:
        send(r, buf, proto_fmt_features(buf, sizeof buf));
        break;
    case MSG_MODE:
        r->zero_mode = m->a ? ZERO_BRAKE : ZERO_COAST;
        break;
    case MSG_NONE:
        break;
    }
    apply_outputs(r);
}

void robot_rx(robot_t *r, uint8_t byte, uint32_t now_ms)
{
    msg_t m;
    if (line_reader_feed(&r->reader, byte, now_ms, &m) == PARSE_OK)
        robot_handle(r, &m, now_ms);
}

void robot_on_pulses(robot_t *r, uint16_t raw_l, uint16_t raw_r)
{
    odom_update(&r->odom, raw_l, raw_r);
}

void robot_on_battery_adc(robot_t *r, uint16_t raw)
{
    char buf[PROTO_OUT_MAX];
    if (battery_add(&r->battery, raw))
        send(r, buf, proto_fmt_lowbat(buf, sizeof buf, r->battery.low));
}

static uint16_t median3(const uint16_t *v)
{
    uint16_t a = v[0], b = v[1], c = v[2];
    if (a > b) { uint16_t t = a; a = b; b = t; }
    if (b > c) { uint16_t t = b; b = c; c = t; }
    if (a > b) { uint16_t t = a; a = b; b = t; }
    return b;
}

void robot_on_bumper_adc(robot_t *r, uint16_t raw, uint32_t now_ms)
{
    char buf[PROTO_OUT_MAX];
    if (raw <= BUMPER_NOISE) {
        r->bump_run = 0;
        return;
    }
    r->bump_samples[r->bump_run % BUMPER_SAMPLES] = raw;
    if (r->bump_run < 255)
        r->bump_run++;
    /* Several samples above noise: a contact, not a glitch. The median
     * rejects a sample taken while the ladder was still settling. */
    if (r->bump_run < BUMPER_SAMPLES || r->safety.bumped)
        return;
    bump_step_t step = bumper_classify(median3(r->bump_samples));
    if (step.mask == 0)
        return;
    if (safety_bump(&r->safety, step.mask, now_ms)) {
        set_command(r, 0, 0);
        r->t_indicator = now_ms;
        r->blink_on = true;
        send(r, buf, proto_fmt_bumper(buf, sizeof buf, step.code));
        apply_outputs(r);
    }
}

static void sonar_result(robot_t *r, uint16_t cm)
{
    r->ping_pending = false;
    r->sonar_have = true;
    r->sonar_cm = cm;
    safety_set_sonar(&r->safety, cm);
    if (!safety_sonar_blocks(&r->safety, 1, 1))
        r->sonar_refusing = false;
}

void robot_on_sonar_echo(robot_t *r, uint32_t echo_us, uint32_t now_ms)
{
    (void)now_ms;
    if (r->ping_pending)
        sonar_result(r, sonar_us_to_cm(echo_us));
}

/* -------------------------------------------------------------- tick */

static bool due(uint32_t now, uint32_t *t, uint32_t interval)
{
    if (interval == 0 || (uint32_t)(now - *t) < interval)
        return false;
    return true;
}

void robot_tick(robot_t *r, uint32_t now_ms)
{
    char buf[PROTO_OUT_MAX];
    uint8_t ev = safety_tick(&r->safety, now_ms);

    if (ev & SAFETY_EV_HB_EXPIRED) {
        set_command(r, 0, 0);
        send_event(r, "hb");
    }
    if (ev & SAFETY_EV_BUMP_RESET)
        send_event(r, "br");

    /* Sonar: measure on a fixed cadence, for the safety stop. */
    if (r->ping_pending && (uint32_t)(now_ms - r->t_ping) >= SONAR_TIMEOUT_MS)
        sonar_result(r, SONAR_MAX_CM); /* no echo: stock reports 300 */
    if (!r->ping_pending && (uint32_t)(now_ms - r->t_ping) >= SONAR_PING_MS) {
        r->t_ping = now_ms;
        r->ping_pending = true;
        r->io.sonar_ping(r->io.ctx);
    }
    if (safety_sonar_blocks(&r->safety, r->cmd[0], r->cmd[1])) {
        set_command(r, 0, 0);
        if (!r->sonar_refusing) {
            r->sonar_refusing = true;
            send_event(r, "so");
        }
    }

    if ((uint32_t)(now_ms - r->t_indicator) >= INDICATOR_MS) {
        r->t_indicator = now_ms;
        r->blink_on = !r->blink_on;
    }

    /* Reports, each on its own interval (stock cadence and format). */
    if (r->sonar_have && due(now_ms, &r->t_sonar, r->sonar_ms)) {
        r->t_sonar = now_ms;
        send(r, buf, proto_fmt_sonar(buf, sizeof buf, r->sonar_cm));
    }
    if (r->battery.count > 0 && due(now_ms, &r->t_voltage, r->voltage_ms)) {
        r->t_voltage = now_ms;
        send(r, buf, proto_fmt_voltage(buf, sizeof buf, battery_cv(&r->battery)));
        if (r->battery.low)
            send(r, buf, proto_fmt_lowbat(buf, sizeof buf, true));
    }
    if (due(now_ms, &r->t_wheel, r->wheel_ms)) {
        int32_t rl, rr;
        uint32_t dt = now_ms - r->t_wheel;
        r->t_wheel = now_ms;
        odom_take_rpm(&r->odom, dt, &rl, &rr);
        send(r, buf, proto_fmt_wheel(buf, sizeof buf, rl, rr));
        send(r, buf, proto_fmt_ticks(buf, sizeof buf, r->odom.ticks[0], r->odom.ticks[1]));
    }

    apply_outputs(r);
}
