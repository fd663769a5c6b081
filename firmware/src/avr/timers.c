#include "timers.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

/* 16 MHz / 64 / 256: one overflow every 1024 us = 1 ms + 24 us. The 24 us
 * remainder is accumulated in units of 8 us (3 per overflow, 125 = 1 ms). */
static volatile uint32_t ms_count;
static volatile uint32_t ovf_count;
static volatile uint8_t ms_fract;

ISR(TIMER0_OVF_vect)
{
    uint32_t m = ms_count;
    uint8_t f = (uint8_t)(ms_fract + 3);
    m++;
    if (f >= 125) {
        f = (uint8_t)(f - 125);
        m++;
    }
    ms_fract = f;
    ms_count = m;
    ovf_count++;
}

uint32_t millis(void)
{
    uint32_t m;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { m = ms_count; }
    return m;
}

uint32_t micros(void)
{
    uint32_t o;
    uint8_t t;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        o = ovf_count;
        t = TCNT0;
        /* An overflow that is pending but not yet serviced. */
        if ((TIFR0 & _BV(TOV0)) && t < 255)
            o++;
    }
    return ((o << 8) + t) * 4u;
}

void timers_init(void)
{
    /* Timer0: fast PWM 8-bit (WGM 3), clk/64, overflow interrupt. */
    TCCR0A = _BV(WGM01) | _BV(WGM00);
    TCCR0B = _BV(CS01) | _BV(CS00);
    TIMSK0 = _BV(TOIE0);
    /* Timer1: fast PWM 8-bit (WGM 5), clk/64. */
    TCCR1A = _BV(WGM10);
    TCCR1B = _BV(WGM12) | _BV(CS11) | _BV(CS10);
    /* Timer2: fast PWM 8-bit (WGM 3), clk/64 (CS22 on timer 2). */
    TCCR2A = _BV(WGM21) | _BV(WGM20);
    TCCR2B = _BV(CS22);

    /* All PWM pins are outputs, low. */
    DDRB |= _BV(PB1) | _BV(PB2) | _BV(PB3);
    DDRD |= _BV(PD3) | _BV(PD5) | _BV(PD6);
    PORTB &= (uint8_t)~(_BV(PB1) | _BV(PB2) | _BV(PB3));
    PORTD &= (uint8_t)~(_BV(PD3) | _BV(PD5) | _BV(PD6));
}

typedef struct {
    volatile uint8_t *tccra;
    uint8_t com; /* COMxy1 bit: non-inverting output */
    volatile uint8_t *ocr;
    volatile uint8_t *port;
    uint8_t bit;
} pwm_pin_t;

static const pwm_pin_t pins[] = {
    [PWM_L1] = {&TCCR1A, _BV(COM1B1), &OCR1BL, &PORTB, _BV(PB2)},
    [PWM_L2] = {&TCCR1A, _BV(COM1A1), &OCR1AL, &PORTB, _BV(PB1)},
    [PWM_R1] = {&TCCR0A, _BV(COM0A1), &OCR0A, &PORTD, _BV(PD6)},
    [PWM_R2] = {&TCCR0A, _BV(COM0B1), &OCR0B, &PORTD, _BV(PD5)},
    [PWM_LED_LF] = {&TCCR2A, _BV(COM2B1), &OCR2B, &PORTD, _BV(PD3)},
    [PWM_LED_RF] = {&TCCR2A, _BV(COM2A1), &OCR2A, &PORTB, _BV(PB3)},
};

void pwm_write(pwm_ch_t ch, uint8_t duty)
{
    const pwm_pin_t *p = &pins[ch];
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        if (duty == 0 || duty == 255) {
            *p->tccra &= (uint8_t)~p->com;
            if (duty)
                *p->port |= p->bit;
            else
                *p->port &= (uint8_t)~p->bit;
            *p->ocr = duty;
        } else {
            *p->ocr = duty;
            *p->tccra |= p->com;
        }
    }
}
