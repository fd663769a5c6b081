#include <string.h>

#include "protocol.h"
#include "tests.h"

static parse_result_t parse(const char *s, msg_t *m)
{
    return proto_parse_line(s, strlen(s), m);
}

static void expect_msg(const char *s, msg_type_t type, int32_t a, int32_t b)
{
    msg_t m;
    ck_assert_msg(parse(s, &m) == PARSE_OK, "'%s' should parse", s);
    ck_assert_int_eq(m.type, type);
    ck_assert_int_eq(m.a, a);
    ck_assert_int_eq(m.b, b);
}

static void expect_reject(const char *s, parse_result_t why)
{
    msg_t m = {MSG_NONE, 111, 222, 'x'};
    parse_result_t r = parse(s, &m);
    ck_assert_msg(r == why, "'%s': expected %d got %d", s, why, r);
    /* Rejection leaves the output untouched: no partial side effect. */
    ck_assert_int_eq(m.type, MSG_NONE);
    ck_assert_int_eq(m.a, 111);
    ck_assert_int_eq(m.b, 222);
}

START_TEST(parse_every_message)
{
    msg_t m;
    expect_msg("c100,-100", MSG_CONTROL, 100, -100);
    expect_msg("c-255,255", MSG_CONTROL, -255, 255);
    expect_msg("c0,0", MSG_CONTROL, 0, 0);
    expect_msg("h250", MSG_HEARTBEAT, 250, 0);
    expect_msg("h60000", MSG_HEARTBEAT, 60000, 0);
    expect_msg("i1,0", MSG_INDICATOR, 1, 0);
    expect_msg("i0,1", MSG_INDICATOR, 0, 1);
    expect_msg("l255,0", MSG_LIGHT, 255, 0);
    expect_msg("l10,200", MSG_LIGHT, 10, 200);
    expect_msg("s500", MSG_SONAR_MS, 500, 0);
    expect_msg("s0", MSG_SONAR_MS, 0, 0);
    expect_msg("v1000", MSG_VOLTAGE_MS, 1000, 0);
    expect_msg("w200", MSG_WHEEL_MS, 200, 0);
    expect_msg("b750", MSG_BUMPER_MS, 750, 0);
    expect_msg("f", MSG_FEATURES, 0, 0);
    expect_msg("m1", MSG_MODE, 1, 0);
    expect_msg("m0", MSG_MODE, 0, 0);
    ck_assert_int_eq(parse("ny,1", &m), PARSE_OK);
    ck_assert_int_eq(m.type, MSG_NOTIFY);
    ck_assert_int_eq(m.led, 'y');
    ck_assert_int_eq(m.a, 1);
    ck_assert_int_eq(parse("ng,0", &m), PARSE_OK);
    ck_assert_int_eq(m.led, 'g');
    ck_assert_int_eq(parse("nb,1", &m), PARSE_OK);
    ck_assert_int_eq(m.led, 'b');
    /* CRLF from a Windows-style host is fine. */
    expect_msg("c5,6\r", MSG_CONTROL, 5, 6);
}
END_TEST

START_TEST(parse_malformed)
{
    /* unknown letters */
    expect_reject("x1", PARSE_UNKNOWN);
    expect_reject("C100,100", PARSE_UNKNOWN);
    expect_reject("r", PARSE_UNKNOWN);
    expect_reject(" c1,1", PARSE_UNKNOWN);
    expect_reject("\x01", PARSE_UNKNOWN);
    /* missing fields */
    expect_reject("c", PARSE_SYNTAX);
    expect_reject("c100", PARSE_SYNTAX);
    expect_reject("c100,", PARSE_SYNTAX);
    expect_reject("c,100", PARSE_SYNTAX);
    expect_reject("h", PARSE_SYNTAX);
    expect_reject("i1", PARSE_SYNTAX);
    expect_reject("l5", PARSE_SYNTAX);
    expect_reject("s", PARSE_SYNTAX);
    expect_reject("v", PARSE_SYNTAX);
    expect_reject("w", PARSE_SYNTAX);
    expect_reject("b", PARSE_SYNTAX);
    expect_reject("n", PARSE_SYNTAX);
    expect_reject("ny", PARSE_SYNTAX);
    expect_reject("ny,", PARSE_SYNTAX);
    expect_reject("m", PARSE_SYNTAX);
    /* extra fields or characters */
    expect_reject("c1,2,3", PARSE_SYNTAX);
    expect_reject("c1,2 ", PARSE_SYNTAX);
    expect_reject("c1:2", PARSE_SYNTAX);
    expect_reject("h250,1", PARSE_SYNTAX);
    expect_reject("i1,1,1", PARSE_SYNTAX);
    expect_reject("ny,1,1", PARSE_SYNTAX);
    expect_reject("fx", PARSE_SYNTAX);
    expect_reject("f1", PARSE_SYNTAX);
    expect_reject("c1\r\r", PARSE_SYNTAX);
    expect_reject("c1,2\rx", PARSE_SYNTAX);
    /* bad numbers */
    expect_reject("c+1,1", PARSE_SYNTAX);
    expect_reject("c--1,1", PARSE_SYNTAX);
    expect_reject("c1.5,1", PARSE_SYNTAX);
    expect_reject("c0x10,1", PARSE_SYNTAX);
    expect_reject("c-,1", PARSE_SYNTAX);
    expect_reject("h1234567", PARSE_SYNTAX);
    expect_reject("h99999999999999999999", PARSE_SYNTAX);
    expect_reject("nx,1", PARSE_SYNTAX);
    expect_reject("nyy,1", PARSE_SYNTAX);
    /* out of range */
    expect_reject("c256,0", PARSE_RANGE);
    expect_reject("c0,-256", PARSE_RANGE);
    expect_reject("c999999,0", PARSE_RANGE);
    expect_reject("h0", PARSE_RANGE);
    expect_reject("h-5", PARSE_RANGE);
    expect_reject("h60001", PARSE_RANGE);
    expect_reject("i2,0", PARSE_RANGE);
    expect_reject("i0,-1", PARSE_RANGE);
    expect_reject("l256,0", PARSE_RANGE);
    expect_reject("l0,-1", PARSE_RANGE);
    expect_reject("s-1", PARSE_RANGE);
    expect_reject("v60001", PARSE_RANGE);
    expect_reject("w-20", PARSE_RANGE);
    expect_reject("b100000", PARSE_RANGE);
    expect_reject("ny,2", PARSE_RANGE);
    expect_reject("m2", PARSE_RANGE);
    /* empty */
    expect_reject("", PARSE_EMPTY);
    expect_reject("\r", PARSE_EMPTY);
}
END_TEST

START_TEST(parse_length_limit)
{
    char line[LINE_MAX_LEN + 2];
    msg_t m;
    /* Exactly LINE_MAX_LEN characters is still a line (here: a bad one). */
    memset(line, '0', sizeof line);
    line[0] = 'h';
    ck_assert_int_eq(proto_parse_line(line, LINE_MAX_LEN, &m), PARSE_SYNTAX);
    ck_assert_int_eq(proto_parse_line(line, LINE_MAX_LEN + 1, &m), PARSE_TOO_LONG);
}
END_TEST

START_TEST(format_commands_round_trip)
{
    const msg_t cases[] = {
        {MSG_CONTROL, -255, 255, 0}, {MSG_CONTROL, 0, 17, 0}, {MSG_HEARTBEAT, 250, 0, 0},
        {MSG_INDICATOR, 1, 0, 0},    {MSG_LIGHT, 255, 3, 0},  {MSG_SONAR_MS, 0, 0, 0},
        {MSG_VOLTAGE_MS, 1000, 0, 0}, {MSG_WHEEL_MS, 60000, 0, 0}, {MSG_BUMPER_MS, 750, 0, 0},
        {MSG_NOTIFY, 1, 0, 'g'},     {MSG_FEATURES, 0, 0, 0}, {MSG_MODE, 1, 0, 0},
    };
    for (size_t i = 0; i < sizeof cases / sizeof cases[0]; i++) {
        char buf[40];
        msg_t back;
        size_t n = proto_format_command(&cases[i], buf, sizeof buf);
        ck_assert_uint_gt(n, 1);
        ck_assert_int_eq(buf[n - 1], '\n');
        ck_assert_int_eq(proto_parse_line(buf, n - 1, &back), PARSE_OK);
        ck_assert_int_eq(back.type, cases[i].type);
        ck_assert_int_eq(back.a, cases[i].a);
        if (cases[i].type != MSG_NOTIFY)
            ck_assert_int_eq(back.b, cases[i].b);
        else
            ck_assert_int_eq(back.led, cases[i].led);
    }
    char small[3];
    ck_assert_uint_eq(proto_format_command(&cases[0], small, sizeof small), 0);
}
END_TEST

START_TEST(format_reports)
{
    char b[PROTO_OUT_MAX];
    ck_assert_uint_eq(proto_fmt_ready(b, sizeof b), 3);
    ck_assert_str_eq(b, "r\r\n");
    proto_fmt_features(b, sizeof b);
    ck_assert_str_eq(b, "fRTR_TT:v:i:s:b:wf:wb:lf:lb:ls:t:u:e:m:\r\n");
    proto_fmt_voltage(b, sizeof b, 1198);
    ck_assert_str_eq(b, "v11.98\r\n");
    proto_fmt_voltage(b, sizeof b, 5);
    ck_assert_str_eq(b, "v0.05\r\n");
    proto_fmt_voltage_limit(b, sizeof b, "min", 250);
    ck_assert_str_eq(b, "vmin:2.50\r\n");
    proto_fmt_voltage_limit(b, sizeof b, "max", 1260);
    ck_assert_str_eq(b, "vmax:12.60\r\n");
    proto_fmt_wheel(b, sizeof b, 11765, -50);
    ck_assert_str_eq(b, "w117.65,-0.50\r\n");
    proto_fmt_wheel(b, sizeof b, 0, -100000);
    ck_assert_str_eq(b, "w0.00,-1000.00\r\n");
    proto_fmt_sonar(b, sizeof b, 300);
    ck_assert_str_eq(b, "s300\r\n");
    proto_fmt_sonar(b, sizeof b, 0);
    ck_assert_str_eq(b, "s0\r\n");
    proto_fmt_bumper(b, sizeof b, "lf");
    ck_assert_str_eq(b, "blf\r\n");
    proto_fmt_ticks(b, sizeof b, -2147483647 - 1, 2147483647);
    ck_assert_str_eq(b, "t-2147483648,2147483647\r\n");
    proto_fmt_lowbat(b, sizeof b, true);
    ck_assert_str_eq(b, "u1\r\n");
    proto_fmt_lowbat(b, sizeof b, false);
    ck_assert_str_eq(b, "u0\r\n");
    proto_fmt_event(b, sizeof b, "hb");
    ck_assert_str_eq(b, "ehb\r\n");
    /* A line that does not fit is not truncated: it is refused. */
    ck_assert_uint_eq(proto_fmt_ticks(b, 10, -2147483647, 2147483647), 0);
    ck_assert_uint_eq(proto_fmt_ready(b, 3), 0);
}
END_TEST

static parse_result_t feed(line_reader_t *lr, const char *s, uint32_t now, msg_t *m, int *ok_count)
{
    parse_result_t last = PARSE_EMPTY;
    for (; *s; s++) {
        parse_result_t r = line_reader_feed(lr, (uint8_t)*s, now, m);
        if (r == PARSE_OK)
            (*ok_count)++;
        if (*s == '\n')
            last = r;
    }
    return last;
}

START_TEST(reader_lines)
{
    line_reader_t lr;
    msg_t m;
    int ok = 0;
    line_reader_init(&lr);
    ck_assert_int_eq(feed(&lr, "c10,20\n", 0, &m, &ok), PARSE_OK);
    ck_assert_int_eq(m.a, 10);
    ck_assert_int_eq(feed(&lr, "h250\r\n", 1, &m, &ok), PARSE_OK);
    ck_assert_int_eq(m.type, MSG_HEARTBEAT);
    /* Two lines in one write. */
    ck_assert_int_eq(feed(&lr, "f\nw100\n", 2, &m, &ok), PARSE_OK);
    ck_assert_int_eq(ok, 4);
    ck_assert_int_eq(m.type, MSG_WHEEL_MS);
    /* Empty lines are not errors. */
    ck_assert_int_eq(feed(&lr, "\n\r\n", 3, &m, &ok), PARSE_EMPTY);
    ck_assert_int_eq(lr.rejected, 0);
}
END_TEST

START_TEST(reader_no_newline)
{
    line_reader_t lr;
    msg_t m;
    int ok = 0;
    line_reader_init(&lr);
    /* Without a newline nothing happens... */
    feed(&lr, "c100,100", 0, &m, &ok);
    ck_assert_int_eq(ok, 0);
    /* ...and gluing the next line on makes both invalid. */
    ck_assert_int_eq(feed(&lr, "c50,50\n", 1, &m, &ok), PARSE_SYNTAX);
    ck_assert_int_eq(ok, 0);
    /* A stale partial line is forgotten, so the next line survives. */
    feed(&lr, "c100,1", 10, &m, &ok);
    ck_assert_int_eq(feed(&lr, "h250\n", 10 + LINE_STALE_MS + 1, &m, &ok), PARSE_OK);
    ck_assert_int_eq(m.type, MSG_HEARTBEAT);
    ck_assert_int_eq(lr.rejected, 2);
}
END_TEST

START_TEST(reader_too_long)
{
    line_reader_t lr;
    msg_t m;
    int ok = 0;
    char longline[200];
    line_reader_init(&lr);
    /* A valid message prefix followed by junk beyond the buffer. */
    memset(longline, '5', sizeof longline);
    memcpy(longline, "c100,1", 6);
    longline[sizeof longline - 2] = '\n';
    longline[sizeof longline - 1] = '\0';
    ck_assert_int_eq(feed(&lr, longline, 0, &m, &ok), PARSE_TOO_LONG);
    ck_assert_int_eq(ok, 0);
    /* Exactly LINE_MAX_LEN + 1 characters: too long. */
    char edge[LINE_MAX_LEN + 3];
    memset(edge, '0', sizeof edge);
    edge[0] = 'h';
    edge[LINE_MAX_LEN + 1] = '\n';
    edge[LINE_MAX_LEN + 2] = '\0';
    ck_assert_int_eq(feed(&lr, edge, 1, &m, &ok), PARSE_TOO_LONG);
    /* The reader recovers at once. */
    ck_assert_int_eq(feed(&lr, "c1,2\n", 2, &m, &ok), PARSE_OK);
    ck_assert_int_eq(m.b, 2);
    /* A maximal valid line with CRLF fits. */
    ck_assert_int_eq(feed(&lr, "c-255,-255\r\n", 3, &m, &ok), PARSE_OK);
}
END_TEST

Suite *protocol_suite(void)
{
    Suite *s = suite_create("protocol");
    TCase *tc = tcase_create("core");
    tcase_add_test(tc, parse_every_message);
    tcase_add_test(tc, parse_malformed);
    tcase_add_test(tc, parse_length_limit);
    tcase_add_test(tc, format_commands_round_trip);
    tcase_add_test(tc, format_reports);
    tcase_add_test(tc, reader_lines);
    tcase_add_test(tc, reader_no_newline);
    tcase_add_test(tc, reader_too_long);
    suite_add_tcase(s, tc);
    return s;
}
