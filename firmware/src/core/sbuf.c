#include "sbuf.h"

void sbuf_init(sbuf_t *s, char *buf, size_t cap)
{
    s->buf = buf;
    s->cap = cap;
    s->len = 0;
    s->ok = cap > 0;
    if (cap > 0)
        buf[0] = '\0';
}

void sbuf_char(sbuf_t *s, char c)
{
    if (!s->ok || s->len + 1 >= s->cap) {
        s->ok = false;
        return;
    }
    s->buf[s->len++] = c;
    s->buf[s->len] = '\0';
}

void sbuf_str(sbuf_t *s, const char *str)
{
    while (*str)
        sbuf_char(s, *str++);
}

static void sbuf_uint(sbuf_t *s, uint32_t v)
{
    char tmp[10];
    uint8_t n = 0;
    do {
        tmp[n++] = (char)('0' + v % 10u);
        v /= 10u;
    } while (v && n < sizeof tmp);
    while (n)
        sbuf_char(s, tmp[--n]);
}

void sbuf_int(sbuf_t *s, int32_t v)
{
    /* Work in unsigned so INT32_MIN does not overflow on negation. */
    uint32_t mag = (uint32_t)v;
    if (v < 0) {
        sbuf_char(s, '-');
        mag = 0u - mag;
    }
    sbuf_uint(s, mag);
}

void sbuf_fixed2(sbuf_t *s, int32_t v)
{
    uint32_t mag = (uint32_t)v;
    if (v < 0) {
        sbuf_char(s, '-');
        mag = 0u - mag;
    }
    sbuf_uint(s, mag / 100u);
    sbuf_char(s, '.');
    sbuf_char(s, (char)('0' + (mag / 10u) % 10u));
    sbuf_char(s, (char)('0' + mag % 10u));
}
