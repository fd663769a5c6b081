/*
 * AVR entry point: wires the HAL to the portable robot core and sleeps
 * between interrupts. All behaviour lives in src/core/robot.c.
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>

#include "../core/robot.h"
#include "adc.h"
#include "board.h"
#include "encoders.h"
#include "sonar.h"
#include "timers.h"
#include "uart.h"

static robot_t robot;

/* The watchdog stays armed after a watchdog reset; turn it off before the
 * C runtime's init can take longer than its timeout. */
void wdt_early_off(void) __attribute__((naked, used, section(".init3")));
void wdt_early_off(void)
{
    MCUSR = 0;
    wdt_disable();
}

static bool io_write(void *ctx, const char *data, size_t len)
{
    (void)ctx;
    return uart_write_all(data, len);
}

static void io_motors(void *ctx, motor_pwm_t left, motor_pwm_t right)
{
    (void)ctx;
    pwm_write(PWM_L1, left.pin1);
    pwm_write(PWM_L2, left.pin2);
    pwm_write(PWM_R1, right.pin1);
    pwm_write(PWM_R2, right.pin2);
}

static void set_pin(volatile uint8_t *port, uint8_t bit, bool on)
{
    if (on)
        *port |= bit;
    else
        *port &= (uint8_t)~bit;
}

static void io_lights(void *ctx, const robot_lights_t *l)
{
    (void)ctx;
    pwm_write(PWM_LED_LF, l->front);
    pwm_write(PWM_LED_RF, l->front);
    set_pin(&PORTC, _BV(PC5), l->left_rear);
    set_pin(&PORTB, _BV(PB4), l->right_rear);
    set_pin(&PORTB, _BV(PB5), l->y);
    set_pin(&PORTC, _BV(PC0), l->g);
    set_pin(&PORTC, _BV(PC1), l->b);
}

static void io_sonar_ping(void *ctx)
{
    (void)ctx;
    sonar_ping();
}

static const robot_io_t io = {
    .ctx = 0,
    .write = io_write,
    .motors = io_motors,
    .lights = io_lights,
    .sonar_ping = io_sonar_ping,
};

int main(void)
{
    uint16_t enc_l, enc_r;

    DDRB |= _BV(PB4) | _BV(PB5);
    DDRC |= _BV(PC0) | _BV(PC1) | _BV(PC5);
    timers_init();
    uart_init();
    encoders_init();
    adc_init();
    sonar_init();
    sei();
    /* If the loop ever hangs, the watchdog resets the MCU, which stops the
     * motors (all pins low) and announces itself with a fresh "r". */
    wdt_enable(WDTO_250MS);

    encoders_read(&enc_l, &enc_r);
    robot_init(&robot, &io, millis(), enc_l, enc_r);

    for (;;) {
        uint32_t now = millis();
        int16_t c;
        uint8_t ch;
        uint16_t value;
        uint32_t echo_us;

        wdt_reset();
        /* Pulses first: those counted so far belong to the direction that
         * was commanded before any new command in the RX buffer. */
        encoders_read(&enc_l, &enc_r);
        robot_on_pulses(&robot, enc_l, enc_r);
        while ((c = uart_getc()) >= 0)
            robot_rx(&robot, (uint8_t)c, now);
        if (adc_poll(now, &ch, &value)) {
            if (ch == ADC_CH_BUMPER)
                robot_on_bumper_adc(&robot, value, now);
            else
                robot_on_battery_adc(&robot, value);
        }
        if (sonar_poll(&echo_us))
            robot_on_sonar_echo(&robot, echo_us, now);
        robot_tick(&robot, now);

        /* Sleep until the next interrupt (at the latest the 1 ms timer
         * tick). Interrupts stay off between the check and the sleep so a
         * byte arriving in between cannot be left waiting a whole tick. */
        cli();
        if (uart_rx_empty() && !sonar_done()) {
            set_sleep_mode(SLEEP_MODE_IDLE);
            sleep_enable();
            sei();
            sleep_cpu();
            sleep_disable();
        }
        sei();
    }
}
