#include "protocol.h"

#include "sbuf.h"

/* ---------------------------------------------------------------- parse */

/* Strict decimal: optional '-', 1..6 digits, nothing else. Six digits are
 * enough for every field (max 60000) and keep the value far from overflow. */
static bool parse_int(const char **p, const char *end, int32_t *out)
{
    const char *s = *p;
    bool neg = false;
    int32_t v = 0;
    uint8_t digits = 0;

    if (s < end && *s == '-') {
        neg = true;
        s++;
    }
    while (s < end && *s >= '0' && *s <= '9') {
        if (++digits > 6)
            return false;
        v = v * 10 + (*s - '0');
        s++;
    }
    if (digits == 0)
        return false;
    *out = neg ? -v : v;
    *p = s;
    return true;
}

/* Parse exactly `n` comma-separated integers covering [p, end). */
static parse_result_t parse_fields(const char *p, const char *end, uint8_t n, int32_t *vals)
{
    for (uint8_t i = 0; i < n; i++) {
        if (i > 0) {
            if (p >= end || *p != ',')
                return PARSE_SYNTAX;
            p++;
        }
        if (!parse_int(&p, end, &vals[i]))
            return PARSE_SYNTAX;
    }
    return p == end ? PARSE_OK : PARSE_SYNTAX;
}

static bool in_range(int32_t v, int32_t lo, int32_t hi)
{
    return v >= lo && v <= hi;
}

parse_result_t proto_parse_line(const char *line, size_t len, msg_t *out)
{
    int32_t v[2] = {0, 0};
    parse_result_t r;
    msg_t m = {MSG_NONE, 0, 0, 0};

    if (len > 0 && line[len - 1] == '\r')
        len--;
    if (len == 0)
        return PARSE_EMPTY;
    if (len > LINE_MAX_LEN)
        return PARSE_TOO_LONG;

    const char *p = line + 1;
    const char *end = line + len;

    switch (line[0]) {
    case 'c':
    case 'i':
    case 'l': {
        r = parse_fields(p, end, 2, v);
        if (r != PARSE_OK)
            return r;
        int32_t lo = line[0] == 'c' ? -255 : 0;
        int32_t hi = line[0] == 'i' ? 1 : 255;
        if (!in_range(v[0], lo, hi) || !in_range(v[1], lo, hi))
            return PARSE_RANGE;
        m.type = line[0] == 'c' ? MSG_CONTROL : line[0] == 'i' ? MSG_INDICATOR : MSG_LIGHT;
        break;
    }
    case 'h':
    case 's':
    case 'v':
    case 'w':
    case 'b':
    case 'm': {
        r = parse_fields(p, end, 1, v);
        if (r != PARSE_OK)
            return r;
        int32_t lo = line[0] == 'h' ? 1 : 0;
        int32_t hi = line[0] == 'm' ? 1 : MS_ARG_MAX;
        if (!in_range(v[0], lo, hi))
            return PARSE_RANGE;
        switch (line[0]) {
        case 'h': m.type = MSG_HEARTBEAT; break;
        case 's': m.type = MSG_SONAR_MS; break;
        case 'v': m.type = MSG_VOLTAGE_MS; break;
        case 'w': m.type = MSG_WHEEL_MS; break;
        case 'b': m.type = MSG_BUMPER_MS; break;
        default: m.type = MSG_MODE; break;
        }
        break;
    }
    case 'n':
        if (end - p < 3 || (p[0] != 'y' && p[0] != 'g' && p[0] != 'b') || p[1] != ',')
            return PARSE_SYNTAX;
        m.led = p[0];
        r = parse_fields(p + 2, end, 1, v);
        if (r != PARSE_OK)
            return r;
        if (!in_range(v[0], 0, 1))
            return PARSE_RANGE;
        m.type = MSG_NOTIFY;
        break;
    case 'f':
        if (p != end)
            return PARSE_SYNTAX;
        m.type = MSG_FEATURES;
        break;
    default:
        return PARSE_UNKNOWN;
    }
    m.a = v[0];
    m.b = v[1];
    *out = m;
    return PARSE_OK;
}

size_t proto_format_command(const msg_t *m, char *buf, size_t cap)
{
    static const char letters[] = {
        [MSG_CONTROL] = 'c', [MSG_HEARTBEAT] = 'h', [MSG_INDICATOR] = 'i',
        [MSG_LIGHT] = 'l',   [MSG_SONAR_MS] = 's',  [MSG_VOLTAGE_MS] = 'v',
        [MSG_WHEEL_MS] = 'w', [MSG_BUMPER_MS] = 'b', [MSG_NOTIFY] = 'n',
        [MSG_FEATURES] = 'f', [MSG_MODE] = 'm',
    };
    sbuf_t s;
    if (m->type <= MSG_NONE || m->type > MSG_MODE)
        return 0;
    sbuf_init(&s, buf, cap);
    sbuf_char(&s, letters[m->type]);
    switch (m->type) {
    case MSG_CONTROL:
    case MSG_INDICATOR:
    case MSG_LIGHT:
        sbuf_int(&s, m->a);
        sbuf_char(&s, ',');
        sbuf_int(&s, m->b);
        break;
    case MSG_NOTIFY:
        sbuf_char(&s, m->led);
        sbuf_char(&s, ',');
        sbuf_int(&s, m->a);
        break;
    case MSG_FEATURES:
        break;
    default:
        sbuf_int(&s, m->a);
        break;
    }
    sbuf_char(&s, '\n');
    return s.ok ? s.len : 0;
}

/* ---------------------------------------------------------- line reader */

void line_reader_init(line_reader_t *lr)
{
    lr->len = 0;
    lr->overflow = false;
    lr->last_ms = 0;
    lr->rejected = 0;
}

parse_result_t line_reader_feed(line_reader_t *lr, uint8_t c, uint32_t now_ms, msg_t *out)
{
    if ((lr->len > 0 || lr->overflow) && (uint32_t)(now_ms - lr->last_ms) > LINE_STALE_MS) {
        /* The rest of that line never came: forget it. */
        lr->len = 0;
        lr->overflow = false;
        lr->rejected++;
    }
    lr->last_ms = now_ms;

    if (c == '\n') {
        parse_result_t r = lr->overflow ? PARSE_TOO_LONG : proto_parse_line(lr->buf, lr->len, out);
        lr->len = 0;
        lr->overflow = false;
        if (r != PARSE_OK && r != PARSE_EMPTY)
            lr->rejected++;
        return r == PARSE_EMPTY ? PARSE_EMPTY : r;
    }
    if (lr->overflow)
        return PARSE_EMPTY;
    /* Room for LINE_MAX_LEN chars plus an optional '\r'. */
    if (lr->len >= LINE_MAX_LEN + (c == '\r' ? 1u : 0u)) {
        lr->overflow = true;
        return PARSE_EMPTY;
    }
    lr->buf[lr->len++] = (char)c;
    return PARSE_EMPTY;
}

/* ----------------------------------------------------------- formatters */

static size_t finish(sbuf_t *s)
{
    sbuf_str(s, "\r\n");
    return s->ok ? s->len : 0;
}

size_t proto_fmt_ready(char *buf, size_t cap)
{
    sbuf_t s;
    sbuf_init(&s, buf, cap);
    sbuf_char(&s, 'r');
    return finish(&s);
}

size_t proto_fmt_features(char *buf, size_t cap)
{
    sbuf_t s;
    sbuf_init(&s, buf, cap);
    sbuf_char(&s, 'f');
    sbuf_str(&s, ROBOT_TYPE ":v:i:s:b:wf:wb:lf:lb:ls:t:u:e:m:");
    return finish(&s);
}

size_t proto_fmt_voltage(char *buf, size_t cap, int32_t centivolts)
{
    sbuf_t s;
    sbuf_init(&s, buf, cap);
    sbuf_char(&s, 'v');
    sbuf_fixed2(&s, centivolts);
    return finish(&s);
}

size_t proto_fmt_voltage_limit(char *buf, size_t cap, const char *name, int32_t centivolts)
{
    sbuf_t s;
    sbuf_init(&s, buf, cap);
    sbuf_char(&s, 'v');
    sbuf_str(&s, name);
    sbuf_char(&s, ':');
    sbuf_fixed2(&s, centivolts);
    return finish(&s);
}

size_t proto_fmt_wheel(char *buf, size_t cap, int32_t rpm_l_x100, int32_t rpm_r_x100)
{
    sbuf_t s;
    sbuf_init(&s, buf, cap);
    sbuf_char(&s, 'w');
    sbuf_fixed2(&s, rpm_l_x100);
    sbuf_char(&s, ',');
    sbuf_fixed2(&s, rpm_r_x100);
    return finish(&s);
}

size_t proto_fmt_sonar(char *buf, size_t cap, uint16_t cm)
{
    sbuf_t s;
    sbuf_init(&s, buf, cap);
    sbuf_char(&s, 's');
    sbuf_int(&s, cm);
    return finish(&s);
}

size_t proto_fmt_bumper(char *buf, size_t cap, const char *code)
{
    sbuf_t s;
    sbuf_init(&s, buf, cap);
    sbuf_char(&s, 'b');
    sbuf_str(&s, code);
    return finish(&s);
}

size_t proto_fmt_ticks(char *buf, size_t cap, int32_t left, int32_t right)
{
    sbuf_t s;
    sbuf_init(&s, buf, cap);
    sbuf_char(&s, 't');
    sbuf_int(&s, left);
    sbuf_char(&s, ',');
    sbuf_int(&s, right);
    return finish(&s);
}

size_t proto_fmt_lowbat(char *buf, size_t cap, bool low)
{
    sbuf_t s;
    sbuf_init(&s, buf, cap);
    sbuf_char(&s, 'u');
    sbuf_char(&s, low ? '1' : '0');
    return finish(&s);
}

size_t proto_fmt_event(char *buf, size_t cap, const char *code)
{
    sbuf_t s;
    sbuf_init(&s, buf, cap);
    sbuf_char(&s, 'e');
    sbuf_str(&s, code);
    return finish(&s);
}
