/*
 * obemu: the robot in an emulator.
 *
 * Runs the real firmware ELF in simavr (ATmega328P, 16 MHz, paced to real
 * time), bridges its USART0 to a pseudo-terminal, and plays the hardware:
 *   - wheel encoders: pulses whose rate follows the PWM duty on the motor
 *     pins (or a fixed rpm set with "rpm L R"),
 *   - sonar: an echo pulse for the set distance after each trigger pulse,
 *   - bumper: the resistor-ladder voltage of a bump code on ADC2,
 *   - battery: the divided battery voltage on ADC6.
 *
 * Usage: obemu [--sonar CM|none] [--battery VOLTS] [--max-rpm RPM]
 *              [--halted] [--no-realtime] firmware.elf
 * --halted keeps the MCU powered off until the "run" command, so a host can
 * open the pty first and see the power-on "r".
 * On start it prints "pty <path>" on stdout; open that path at 115200 8N1.
 * Then it reads commands on stdin, one per line, and answers each with one
 * line on stdout ("ok ...", "state ...", or "err ..."):
 *   sonar <cm>|none      bump <code>|none      battery <volts>
 *   rpm auto | rpm <l> <r>   (wheel speed override, signed rpm)
 *   run                  (power on, after --halted)
 *   reset                (like the DTR reset of a Nano: firmware reboots)
 *   state                (see print_state for the fields)
 *   quit                 (EOF on stdin quits too)
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <poll.h>
#include <pty.h>
#include <signal.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <avr_adc.h>
#include <avr_extint.h>
#include <avr_ioport.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_elf.h>
#include <sim_io.h>
#include <sim_irq.h>
#include <sim_time.h>

#include "config.h"
#include "sensors.h"

#define FREQ 16000000u
#define HW_TICK_US 250u /* encoder waveform resolution */
#define IO_EVERY 4u     /* serve pty/stdin every 4 ticks = 1 ms sim time */

/* ATmega328P data-space addresses of the registers the harness inspects
 * (datasheet "Register Summary"; memory-mapped = I/O address + 0x20). */
enum {
    R_PORTB = 0x25, R_DDRB = 0x24, R_PORTC = 0x28, R_PORTD = 0x2B,
    R_TCCR0A = 0x44, R_OCR0A = 0x47, R_OCR0B = 0x48,
    R_TCCR1A = 0x80, R_OCR1AL = 0x88, R_OCR1BL = 0x8A,
    R_TCCR2A = 0xB0, R_OCR2A = 0xB3, R_OCR2B = 0xB4,
};
#define COMA1 0x80 /* COMxA1: OCxA connected, non-inverting */
#define COMB1 0x20 /* COMxB1 */

static avr_t *avr;
static volatile sig_atomic_t stop_flag;

/* pty bridge */
static int pty_master = -1, pty_slave = -1;
static char pty_name[256];
static uint8_t to_avr[4096];
static size_t to_avr_len;
static uint8_t to_host[8192];
static size_t to_host_len;
static bool uart_xoff;
static avr_irq_t *uart_in;

/* simulated hardware */
static int sonar_cm = -1; /* -1: no echo */
static char bump_code[8] = "none";
static double battery_v = 12.0;
static double max_rpm = 300.0;
static bool rpm_override;
static double rpm_set[2];
static double phase[2][2] = {{0.5, 0.5}, {0.5, 0.5}}; /* [side][sensor], in ticks; starts low */
static int enc_level[2][2];
static uint32_t pulses[2];     /* rising edges generated per side */
static avr_irq_t *enc_irq[2][2];
static avr_irq_t *echo_irq;
static uint32_t tick_count;
static bool io_due;
static bool realtime = true;
static bool halted;
static double max_lag_ms;

/* ------------------------------------------------------------ helpers */

static uint8_t reg(uint16_t addr) { return avr->data[addr]; }

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

static double sim_s(void) { return (double)avr->cycle / FREQ; }

/* Effective duty (0..255) of a timer output: the OCR while the compare
 * unit drives the pin, else the plain PORT level (the firmware disconnects
 * the timer for 0 and 255). */
static int duty(uint16_t tccr, uint8_t com, uint16_t ocr, uint16_t port, uint8_t bit)
{
    if (reg(tccr) & com)
        return reg(ocr);
    return (reg(port) & bit) ? 255 : 0;
}

typedef struct { int l1, l2, r1, r2; } pwm4_t;

static pwm4_t read_pwm(void)
{
    pwm4_t p;
    p.l1 = duty(R_TCCR1A, COMB1, R_OCR1BL, R_PORTB, 1 << 2);
    p.l2 = duty(R_TCCR1A, COMA1, R_OCR1AL, R_PORTB, 1 << 1);
    p.r1 = duty(R_TCCR0A, COMA1, R_OCR0A, R_PORTD, 1 << 6);
    p.r2 = duty(R_TCCR0A, COMB1, R_OCR0B, R_PORTD, 1 << 5);
    return p;
}

/* Motor model: speed proportional to the net duty; equal duties (coast:
 * both 0, brake: both 255) stand still. No inertia, on purpose: tests can
 * then predict the rpm exactly. */
static double side_rpm(int side)
{
    if (rpm_override)
        return rpm_set[side];
    pwm4_t p = read_pwm();
    int net = side == 0 ? p.l2 - p.l1 : p.r2 - p.r1;
    return max_rpm * net / 255.0;
}

static uint32_t mv_for_raw(uint32_t raw)
{
    /* Round up so simavr's truncating mV -> code conversion gives raw back. */
    return (raw * 5000u + 1022u) / 1023u;
}

static void apply_adc(void)
{
    uint32_t bump_raw = strcmp(bump_code, "none") ? bumper_raw_for_code(bump_code) : 0;
    avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC2), mv_for_raw(bump_raw));
    double pin_v = battery_v / (double)VOLTAGE_DIVIDER;
    if (pin_v > 5.0)
        pin_v = 5.0;
    if (pin_v < 0)
        pin_v = 0;
    avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC6), (uint32_t)lround(pin_v * 1000.0));
}

/* ----------------------------------------------------------- hardware */

static avr_cycle_count_t hw_tick(avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)a;
    (void)param;
    for (int s = 0; s < 2; s++) {
        double rpm = fabs(side_rpm(s));
        double dticks = rpm / 60.0 * TICKS_PER_REV * HW_TICK_US * 1e-6;
        for (int k = 0; k < 2; k++) {
            phase[s][k] += dticks;
            /* Square wave, the back sensor a quarter period behind the
             * front one so edges never coincide. */
            double ph = phase[s][k] + (k ? 0.25 : 0.0);
            int level = (ph - floor(ph)) < 0.5;
            if (level != enc_level[s][k]) {
                if (level)
                    pulses[s]++;
                enc_level[s][k] = level;
                avr_raise_irq(enc_irq[s][k], (uint32_t)level);
            }
        }
    }
    if (++tick_count % IO_EVERY == 0)
        io_due = true;
    return when + avr_usec_to_cycles(avr, HW_TICK_US);
}

static avr_cycle_count_t echo_fall(avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)a; (void)when; (void)param;
    avr_raise_irq(echo_irq, 0);
    return 0;
}

static avr_cycle_count_t echo_rise(avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)when; (void)param;
    if (sonar_cm < 0)
        return 0;
    avr_raise_irq(echo_irq, 1);
    /* Inverse of the firmware's cm = us * 0.01715, centred in the cm. */
    uint32_t us = (uint32_t)lround((sonar_cm + 0.5) / 0.01715);
    avr_cycle_timer_register_usec(a, us, echo_fall, NULL);
    return 0;
}

static void on_trigger(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)param;
    static uint32_t last;
    /* The echo starts a little after the trigger's falling edge, like the
     * 8-cycle 40 kHz burst of an HC-SR04. */
    if (last && !value && sonar_cm >= 0)
        avr_cycle_timer_register_usec(avr, 200, echo_rise, NULL);
    last = value;
}

static void on_uart_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)param;
    if (to_host_len < sizeof to_host)
        to_host[to_host_len++] = (uint8_t)value;
}

static void on_xon(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)value; (void)param;
    uart_xoff = false;
}

static void on_xoff(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)value; (void)param;
    uart_xoff = true;
}

/* Simavr's own sleep callback would usleep(); pacing is done in pace(). */
static void no_sleep(avr_t *a, avr_cycle_count_t howlong)
{
    (void)a; (void)howlong;
}

/* ---------------------------------------------------------- io + pace */

static void serve_pty(void)
{
    if (to_host_len) {
        ssize_t n = write(pty_master, to_host, to_host_len);
        /* Nobody reading and the pty full: drop, as a disconnected USB
         * serial would; the firmware must never stall on the host. */
        if (n < 0 && (errno == EAGAIN || errno == EIO))
            n = (ssize_t)to_host_len;
        if (n > 0) {
            memmove(to_host, to_host + n, to_host_len - (size_t)n);
            to_host_len -= (size_t)n;
        }
    }
    if (to_avr_len < sizeof to_avr) {
        ssize_t n = read(pty_master, to_avr + to_avr_len, sizeof to_avr - to_avr_len);
        if (n > 0)
            to_avr_len += (size_t)n;
    }
    size_t sent = 0;
    while (sent < to_avr_len && !uart_xoff)
        avr_raise_irq(uart_in, to_avr[sent++]);
    memmove(to_avr, to_avr + sent, to_avr_len - sent);
    to_avr_len -= sent;
}

static void print_state(void)
{
    pwm4_t p = read_pwm();
    uint8_t pc = reg(R_PORTC), pb = reg(R_PORTB);
    printf("state ms=%.0f pwm=%d,%d,%d,%d drive=%d,%d brake=%d,%d rpm=%.2f,%.2f pulses=%u,%u "
           "front=%d,%d rear=%d,%d status=%d,%d,%d sonar=%d bump=%s battery=%.2f lag_ms=%.1f\n",
           sim_s() * 1000.0, p.l1, p.l2, p.r1, p.r2, p.l2 - p.l1, p.r2 - p.r1,
           p.l1 == 255 && p.l2 == 255, p.r1 == 255 && p.r2 == 255, side_rpm(0), side_rpm(1),
           pulses[0], pulses[1],
           duty(R_TCCR2A, COMB1, R_OCR2B, R_PORTD, 1 << 3), duty(R_TCCR2A, COMA1, R_OCR2A, R_PORTB, 1 << 3),
           !!(pc & (1 << 5)), !!(pb & (1 << 4)), !!(pb & (1 << 5)), !!(pc & (1 << 0)), !!(pc & (1 << 1)),
           sonar_cm, bump_code, battery_v, max_lag_ms);
}

static void restore_inputs(void)
{
    for (int s = 0; s < 2; s++)
        for (int k = 0; k < 2; k++)
            avr_raise_irq(enc_irq[s][k], (uint32_t)enc_level[s][k]);
    avr_raise_irq(echo_irq, 0);
    apply_adc();
}

static double base_wall, base_sim;

/* Everything avr_reset() clears (cycle timers, UART flags) or that must
 * start over (input levels, pacing base). Also used at start. */
static void after_reset(void)
{
    uint32_t flags = 0;
    /* simavr echoes UART output to its console and sleeps on polled reads
     * by default; neither is wanted here. */
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    /* simavr's strict level triggering of INT0/INT1 re-runs a poll every
     * cycle (it reads the pin through avr_ioctl): here it took 40 % of the
     * run and held the emulation to 0.44x real time on a 2 GHz Zen 1 core
     * (9x without it). The firmware uses INT0 on any edge only, which the
     * poll does not serve. */
    avr_extint_set_strict_lvl_trig(avr, 0, 0);
    avr_extint_set_strict_lvl_trig(avr, 1, 0);
    uart_xoff = false;
    restore_inputs();
    avr_cycle_timer_cancel(avr, hw_tick, NULL);
    avr_cycle_timer_register_usec(avr, HW_TICK_US, hw_tick, NULL);
    base_wall = now_s();
    base_sim = sim_s();
}

/* A whole number in [lo, hi] ("abc" or "12x" is not 0): false when `s` is not one. */
static bool number(const char *s, double lo, double hi, double *out)
{
    char *end = NULL;
    errno = 0;
    double v = strtod(s, &end);
    if (errno || end == s || *end != '\0' || !isfinite(v) || v < lo || v > hi)
        return false;
    *out = v;
    return true;
}

/* --sonar and `sonar`: a distance in cm, or none (-1); false when it is neither. */
static bool sonar_value(const char *s, int *out)
{
    double v;
    if (!strcmp(s, "none")) {
        *out = -1;
        return true;
    }
    if (!number(s, 0, 1000, &v))
        return false;
    *out = (int)v;
    return true;
}

static void command(char *line)
{
    char *cmd = strtok(line, " \t\r\n");
    char *a1 = strtok(NULL, " \t\r\n");
    char *a2 = strtok(NULL, " \t\r\n");
    if (!cmd) {
        printf("err empty\n");
    } else if (!strcmp(cmd, "sonar") && a1) {
        if (sonar_value(a1, &sonar_cm))
            printf("ok sonar %d\n", sonar_cm);
        else
            printf("err sonar %s: give 0-1000 (cm) or none\n", a1);
    } else if (!strcmp(cmd, "bump") && a1) {
        if (strcmp(a1, "none") && !bumper_raw_for_code(a1)) {
            printf("err unknown bump code %s\n", a1);
        } else {
            snprintf(bump_code, sizeof bump_code, "%s", a1);
            apply_adc();
            printf("ok bump %s\n", bump_code);
        }
    } else if (!strcmp(cmd, "battery") && a1) {
        if (number(a1, 0, 30, &battery_v)) {
            apply_adc();
            printf("ok battery %.2f\n", battery_v);
        } else {
            printf("err battery %s: give 0-30 (V)\n", a1);
        }
    } else if (!strcmp(cmd, "rpm") && a1) {
        double left, right;
        if (!strcmp(a1, "auto")) {
            rpm_override = false;
            printf("ok rpm auto\n");
        } else if (a2 && number(a1, -5000, 5000, &left) && number(a2, -5000, 5000, &right)) {
            rpm_override = true;
            rpm_set[0] = left;
            rpm_set[1] = right;
            printf("ok rpm fixed\n");
        } else {
            printf("err rpm %s %s: give auto, or LEFT RIGHT in -5000..5000\n", a1, a2 ? a2 : "");
        }
    } else if (!strcmp(cmd, "run")) {
        if (halted) {
            halted = false;
            after_reset(); /* pacing starts now */
        }
        printf("ok run\n");
    } else if (!strcmp(cmd, "reset")) {
        avr_reset(avr);
        to_avr_len = 0;
        after_reset();
        printf("ok reset\n");
    } else if (!strcmp(cmd, "state")) {
        print_state();
    } else if (!strcmp(cmd, "quit")) {
        stop_flag = 1;
        printf("ok quit\n");
    } else {
        printf("err unknown command\n");
    }
    fflush(stdout);
}

static void serve_stdin(void)
{
    static char buf[512];
    static size_t len;
    struct pollfd pfd = {STDIN_FILENO, POLLIN, 0};
    if (poll(&pfd, 1, 0) <= 0)
        return;
    ssize_t n = read(STDIN_FILENO, buf + len, sizeof buf - 1 - len);
    if (n <= 0) {
        stop_flag = 1; /* our controller went away */
        return;
    }
    len += (size_t)n;
    char *nl;
    while ((nl = memchr(buf, '\n', len))) {
        *nl = '\0';
        command(buf);
        size_t used = (size_t)(nl - buf) + 1;
        memmove(buf, buf + used, len - used);
        len -= used;
    }
    if (len == sizeof buf - 1)
        len = 0; /* an absurd line: drop it */
}

/* Keep simulated time from running ahead of the wall clock. When the host
 * is too slow the simulation just runs late (the firmware then sees time
 * pass slower, which only makes host deadlines easier); it never rushes
 * to catch up, which would make the firmware's timeouts fire early. */
static void pace(void)
{
    if (!realtime)
        return;
    double ahead = (sim_s() - base_sim) - (now_s() - base_wall);
    if (ahead > 0.0005) {
        struct timespec ts = {0, (long)(ahead * 1e9)};
        nanosleep(&ts, NULL);
    } else if (ahead < -0.020) {
        if (-ahead * 1000.0 > max_lag_ms)
            max_lag_ms = -ahead * 1000.0;
        base_wall = now_s();
        base_sim = sim_s();
    }
}

static void on_signal(int sig)
{
    (void)sig;
    stop_flag = 1;
}

/* stdout carries the control protocol: simavr's messages go to stderr. */
static void log_stderr(avr_t *a, const int level, const char *fmt, va_list ap)
{
    if (level > (a ? a->log : LOG_WARNING))
        return;
    vfprintf(stderr, fmt, ap);
}

static void usage(void)
{
    fprintf(stderr, "usage: obemu [--sonar CM|none] [--battery V] [--max-rpm RPM] [--halted] [--no-realtime] "
                    "firmware.elf\n");
    exit(2);
}

static void bad_option(const char *option, const char *value, const char *want)
{
    fprintf(stderr, "obemu: %s %s: give %s\n", option, value, want);
    exit(2);
}

int main(int argc, char **argv)
{
    const char *elf = NULL;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--sonar") && i + 1 < argc) {
            if (!sonar_value(argv[++i], &sonar_cm))
                bad_option("--sonar", argv[i], "0-1000 (cm) or none");
        } else if (!strcmp(argv[i], "--battery") && i + 1 < argc) {
            if (!number(argv[++i], 0, 30, &battery_v))
                bad_option("--battery", argv[i], "0-30 (V)");
        } else if (!strcmp(argv[i], "--max-rpm") && i + 1 < argc) {
            if (!number(argv[++i], 1, 5000, &max_rpm))
                bad_option("--max-rpm", argv[i], "1-5000");
        } else if (!strcmp(argv[i], "--halted")) {
            halted = true;
        } else if (!strcmp(argv[i], "--no-realtime")) {
            realtime = false;
        } else if (argv[i][0] == '-' || elf) {
            usage();
        } else {
            elf = argv[i];
        }
    }
    if (!elf)
        usage();

    /* Die with the test process that started us, whatever happens to it. */
    prctl(PR_SET_PDEATHSIG, SIGTERM);
    signal(SIGTERM, on_signal);
    signal(SIGINT, on_signal);
    signal(SIGPIPE, SIG_IGN);

    avr_global_logger_set(log_stderr);
    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(elf, &fw) != 0) {
        fprintf(stderr, "obemu: cannot read %s\n", elf);
        return 1;
    }
    avr = avr_make_mcu_by_name("atmega328p");
    if (!avr || avr_init(avr) != 0) {
        fprintf(stderr, "obemu: simavr has no atmega328p\n");
        return 1;
    }
    fw.frequency = FREQ;
    avr->log = LOG_WARNING;
    avr_load_firmware(avr, &fw);
    avr->frequency = FREQ;
    avr->vcc = avr->avcc = avr->aref = 5000;
    avr->sleep = no_sleep;
    avr->log = LOG_WARNING;

    /* UART <-> pty. */
    uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), on_uart_out, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), on_xon, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), on_xoff, NULL);

    if (openpty(&pty_master, &pty_slave, pty_name, NULL, NULL) != 0) {
        perror("obemu: openpty");
        return 1;
    }
    struct termios tio;
    tcgetattr(pty_slave, &tio);
    cfmakeraw(&tio);
    cfsetspeed(&tio, B115200);
    tcsetattr(pty_slave, TCSANOW, &tio);
    fcntl(pty_master, F_SETFL, fcntl(pty_master, F_GETFL) | O_NONBLOCK);
    /* pty_slave stays open: without it the master reads EIO whenever the
     * host has the port closed. */

    /* Encoders: [left, right][front, back] = PC3, PC4, PD7, PB0. */
    enc_irq[0][0] = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('C'), 3);
    enc_irq[0][1] = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('C'), 4);
    enc_irq[1][0] = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 7);
    enc_irq[1][1] = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 0);
    echo_irq = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 2);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 4), on_trigger, NULL);
    after_reset();

    printf("pty %s\n", pty_name);
    fflush(stdout);
    int rc = 0;
    while (!stop_flag) {
        if (halted) {
            struct timespec ts = {0, 1000000};
            serve_stdin();
            nanosleep(&ts, NULL);
            continue;
        }
        int st = avr_run(avr);
        if (st == cpu_Done || st == cpu_Crashed) {
            fprintf(stderr, "obemu: firmware %s at pc 0x%x\n", st == cpu_Done ? "stopped" : "crashed", avr->pc);
            rc = 1;
            break;
        }
        if (io_due) {
            io_due = false;
            serve_pty();
            serve_stdin();
            pace();
        }
    }
    avr_terminate(avr);
    close(pty_master);
    close(pty_slave);
    return rc;
}
