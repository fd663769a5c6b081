#include "encoders.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

static volatile uint16_t count_left, count_right;
static volatile uint8_t prev_b, prev_c, prev_d;

#define MASK_B _BV(PB0)             /* RB */
#define MASK_C (_BV(PC3) | _BV(PC4)) /* LF, LB */
#define MASK_D _BV(PD7)             /* RF */

void encoders_init(void)
{
    /* Inputs with pull-ups (open-collector optical sensors). */
    DDRB &= (uint8_t)~MASK_B;
    PORTB |= MASK_B;
    DDRC &= (uint8_t)~MASK_C;
    PORTC |= MASK_C;
    DDRD &= (uint8_t)~MASK_D;
    PORTD |= MASK_D;
    prev_b = PINB;
    prev_c = PINC;
    prev_d = PIND;
    PCMSK0 = MASK_B;
    PCMSK1 = MASK_C;
    PCMSK2 = MASK_D;
    PCIFR = _BV(PCIF0) | _BV(PCIF1) | _BV(PCIF2);
    PCICR = _BV(PCIE0) | _BV(PCIE1) | _BV(PCIE2);
}

ISR(PCINT0_vect)
{
    uint8_t now = PINB;
    if (now & (uint8_t)~prev_b & _BV(PB0))
        count_right++;
    prev_b = now;
}

ISR(PCINT1_vect)
{
    uint8_t now = PINC;
    uint8_t rising = now & (uint8_t)~prev_c;
    if (rising & _BV(PC3))
        count_left++;
    if (rising & _BV(PC4))
        count_left++;
    prev_c = now;
}

ISR(PCINT2_vect)
{
    uint8_t now = PIND;
    if (now & (uint8_t)~prev_d & _BV(PD7))
        count_right++;
    prev_d = now;
}

void encoders_read(uint16_t *left, uint16_t *right)
{
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        *left = count_left;
        *right = count_right;
    }
}
