/*
 * The serial protocol (see firmware/README.md for the full table).
 *
 * Host -> robot lines are parsed strictly: a line is either exactly one
 * well-formed message or it is rejected as a whole, so a malformed line can
 * never have a partial side effect.  Robot -> host lines are formatted here
 * too, so the unit tests pin every byte the host sees.
 */
#ifndef FW_PROTOCOL_H
#define FW_PROTOCOL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "config.h"

typedef enum {
    MSG_NONE = 0,
    MSG_CONTROL,    /* c<l>,<r>   -255..255 each */
    MSG_HEARTBEAT,  /* h<ms>      1..60000 */
    MSG_INDICATOR,  /* i<l>,<r>   0..1 each */
    MSG_LIGHT,      /* l<f>,<b>   0..255 each */
    MSG_SONAR_MS,   /* s<ms>      0..60000 (0 = reports off) */
    MSG_VOLTAGE_MS, /* v<ms>      0..60000 */
    MSG_WHEEL_MS,   /* w<ms>      0..60000 */
    MSG_BUMPER_MS,  /* b<ms>      0..60000 bumper reset time */
    MSG_NOTIFY,     /* n<y|g|b>,<0|1> status LEDs */
    MSG_FEATURES,   /* f */
    MSG_MODE        /* m<0|1>     extension: zero command coasts (0) or brakes (1) */
} msg_type_t;

typedef struct {
    msg_type_t type;
    int32_t a; /* first numeric field (or the only one) */
    int32_t b; /* second numeric field */
    char led;  /* MSG_NOTIFY: 'y', 'g' or 'b' */
} msg_t;

/* Why a line was rejected (for tests and counters; never sent to the host,
 * since a stock host would not understand it). */
typedef enum {
    PARSE_OK = 0,
    PARSE_EMPTY,
    PARSE_UNKNOWN,   /* unknown header letter */
    PARSE_SYNTAX,    /* missing/extra field, bad character */
    PARSE_RANGE,     /* number out of range */
    PARSE_TOO_LONG,  /* line longer than LINE_MAX_LEN */
} parse_result_t;

/* Parse one line without its terminator (a trailing '\r' is tolerated). */
parse_result_t proto_parse_line(const char *line, size_t len, msg_t *out);

/* Host-side formatter of a host->robot message (used by the tests to
 * round-trip every message; also handy for a C host). Returns length or 0. */
size_t proto_format_command(const msg_t *m, char *buf, size_t cap);

/* Line assembly from a byte stream. */
typedef struct {
    char buf[LINE_MAX_LEN + 1];
    uint8_t len;
    bool overflow; /* current line exceeded the buffer: drop until '\n' */
    uint32_t last_ms;
    uint16_t rejected; /* lines dropped (any parse_result_t but OK) */
} line_reader_t;

void line_reader_init(line_reader_t *lr);
/* Feed one byte. Returns PARSE_OK and fills *out when a valid line ends;
 * returns PARSE_EMPTY while a line is still being assembled. */
parse_result_t line_reader_feed(line_reader_t *lr, uint8_t c, uint32_t now_ms, msg_t *out);

/* ---- robot -> host formatters. Each writes one full line ending "\r\n"
 * (Arduino's println, as the stock firmware sends) and returns its length,
 * or 0 when it does not fit (the caller then drops it). */
#define PROTO_OUT_MAX 48u

size_t proto_fmt_ready(char *buf, size_t cap);
/* fRTR_TT:v:i:s:b:wf:wb:lf:lb:ls:t:u:e:m: */
size_t proto_fmt_features(char *buf, size_t cap);
size_t proto_fmt_voltage(char *buf, size_t cap, int32_t centivolts);
/* The answer to v<ms>, as stock: "vmin:2.50", "vlow:9.00", "vmax:12.60". */
size_t proto_fmt_voltage_limit(char *buf, size_t cap, const char *name, int32_t centivolts);
size_t proto_fmt_wheel(char *buf, size_t cap, int32_t rpm_l_x100, int32_t rpm_r_x100);
size_t proto_fmt_sonar(char *buf, size_t cap, uint16_t cm);
size_t proto_fmt_bumper(char *buf, size_t cap, const char *code);
/* Extensions (header letters a stock host ignores). */
size_t proto_fmt_ticks(char *buf, size_t cap, int32_t left, int32_t right);
size_t proto_fmt_lowbat(char *buf, size_t cap, bool low);
size_t proto_fmt_event(char *buf, size_t cap, const char *code);

#endif
