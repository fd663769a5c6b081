#include "sonar.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>
#include <util/delay.h>

#include "timers.h"

enum { IDLE, WAIT_RISE, WAIT_FALL, DONE };
static volatile uint8_t state;
static volatile uint32_t t_rise, width;

void sonar_init(void)
{
    DDRD |= _BV(PD4);
    PORTD &= (uint8_t)~_BV(PD4);
    DDRD &= (uint8_t)~_BV(PD2);
    PORTD &= (uint8_t)~_BV(PD2);
    EICRA = _BV(ISC00); /* INT0 on any logical change */
    EIFR = _BV(INTF0);
    EIMSK = _BV(INT0);
    state = IDLE;
}

void sonar_ping(void)
{
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { state = WAIT_RISE; }
    PORTD |= _BV(PD4);
    _delay_us(10);
    PORTD &= (uint8_t)~_BV(PD4);
}

ISR(INT0_vect)
{
    if (PIND & _BV(PD2)) {
        if (state == WAIT_RISE) {
            t_rise = micros();
            state = WAIT_FALL;
        }
    } else if (state == WAIT_FALL) {
        width = micros() - t_rise;
        state = DONE;
    }
}

bool sonar_done(void)
{
    return state == DONE;
}

bool sonar_poll(uint32_t *echo_us)
{
    bool got = false;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        if (state == DONE) {
            *echo_us = width;
            state = IDLE;
            got = true;
        }
    }
    return got;
}
