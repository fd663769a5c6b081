/* Wheel speed sensors on pin-change interrupts: rising edges are counted
 * into one free-running 16-bit counter per side (front + back sensor). */
#ifndef FW_ENCODERS_H
#define FW_ENCODERS_H

#include <stdint.h>

void encoders_init(void);
void encoders_read(uint16_t *left, uint16_t *right);

#endif
