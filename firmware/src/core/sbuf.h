/* A bounded string builder: formatting without printf keeps the AVR image
 * small and makes every formatter trivially overflow-safe (a full buffer
 * only sets ok = false; callers then drop the whole line). */
#ifndef FW_SBUF_H
#define FW_SBUF_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

typedef struct {
    char *buf;
    size_t cap; /* bytes available, including the terminating NUL */
    size_t len;
    bool ok;
} sbuf_t;

void sbuf_init(sbuf_t *s, char *buf, size_t cap);
void sbuf_char(sbuf_t *s, char c);
void sbuf_str(sbuf_t *s, const char *str);
void sbuf_int(sbuf_t *s, int32_t v);
/* v in hundredths, printed as [-]N.NN like Arduino's String(float). */
void sbuf_fixed2(sbuf_t *s, int32_t v);

#endif
