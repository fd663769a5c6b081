#include "uart.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

/* Power-of-two sizes so the index math is a mask. 64 bytes of RX hold two
 * full lines, far more than the host sends per millisecond-loop pass. */
#define RX_SIZE 64u
#define TX_SIZE 128u

static volatile uint8_t rx_buf[RX_SIZE];
static volatile uint8_t rx_head, rx_tail, rx_overruns;
static volatile uint8_t tx_buf[TX_SIZE];
static volatile uint8_t tx_head, tx_tail;

void uart_init(void)
{
    /* U2X: 16 MHz / 8 / (16 + 1) = 117647 baud, -2.1% vs 115200 (Arduino's
     * choice too; within the 8N1 tolerance). */
    UCSR0A = _BV(U2X0);
    UBRR0H = 0;
    UBRR0L = 16;
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

ISR(USART_RX_vect)
{
    uint8_t c = UDR0;
    uint8_t next = (uint8_t)((rx_head + 1u) & (RX_SIZE - 1u));
    if (next == rx_tail) {
        /* Full: drop the byte. The line it belonged to then fails to parse,
         * which is exactly the "ignored without side effects" case. */
        rx_overruns++;
        return;
    }
    rx_buf[rx_head] = c;
    rx_head = next;
}

ISR(USART_UDRE_vect)
{
    if (tx_head == tx_tail) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = tx_buf[tx_tail];
    tx_tail = (uint8_t)((tx_tail + 1u) & (TX_SIZE - 1u));
}

int16_t uart_getc(void)
{
    int16_t c = -1;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        if (rx_head != rx_tail) {
            c = rx_buf[rx_tail];
            rx_tail = (uint8_t)((rx_tail + 1u) & (RX_SIZE - 1u));
        }
    }
    return c;
}

bool uart_rx_empty(void)
{
    return rx_head == rx_tail;
}

uint8_t uart_rx_overruns(void)
{
    return rx_overruns;
}

bool uart_write_all(const char *data, size_t len)
{
    bool ok = false;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        uint8_t used = (uint8_t)((tx_head - tx_tail) & (TX_SIZE - 1u));
        if (len <= (size_t)(TX_SIZE - 1u - used)) {
            for (size_t i = 0; i < len; i++) {
                tx_buf[tx_head] = (uint8_t)data[i];
                tx_head = (uint8_t)((tx_head + 1u) & (TX_SIZE - 1u));
            }
            UCSR0B |= _BV(UDRIE0);
            ok = true;
        }
    }
    return ok;
}
