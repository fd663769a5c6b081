/*
 * Pin map of the ATmega328P (Arduino Nano numbering of the stock RTR_TT
 * body in brackets). The emulator harness (emu/obemu.c) mirrors this table.
 *
 *   left motor   L1 = PB2/OC1B [D10]   L2 = PB1/OC1A [D9]
 *   right motor  R1 = PD6/OC0A [D6]    R2 = PD5/OC0B [D5]
 *   encoders     LF = PC3 [A3]  LB = PC4 [A4]  RF = PD7 [D7]  RB = PB0 [D8]
 *   sonar        trigger = PD4 [D4]    echo = PD2/INT0 [D2]
 *   indicators / back LEDs   left = PC5 [A5]   right = PB4 [D12]
 *   front LEDs   left = PD3/OC2B [D3]  right = PB3/OC2A [D11]
 *   status LEDs  y = PB5 [D13]  g = PC0 [A0]  b = PC1 [A1]
 *   bumper ladder ADC2 [A2]            battery divider ADC6 [A6]
 */
#ifndef FW_BOARD_H
#define FW_BOARD_H

#define ADC_CH_BUMPER 2
#define ADC_CH_BATTERY 6

#endif
