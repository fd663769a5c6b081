/* USART0 at 115200 8N1 with interrupt-driven ring buffers. */
#ifndef FW_UART_H
#define FW_UART_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

void uart_init(void);
/* Next received byte, or -1. */
int16_t uart_getc(void);
bool uart_rx_empty(void);
/* Queue all of data or nothing (returns false when it does not fit). */
bool uart_write_all(const char *data, size_t len);
uint8_t uart_rx_overruns(void);

#endif
