/* bench/firmware_mac.py: 100 MACs of an authenticated command (31 bytes) between two toggles of PB5, on
   the Fio's ATmega328P at 8 MHz, timed by the simavr harness on the AVR's own cycles. */
#include <avr/io.h>

#include "../core/board.h"

int main(void) {
    static const uint8_t key[BB_KEY_LEN] = {1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16};
    static uint8_t message[BB_AUTH_PAYLOAD_LEN];
    volatile uint64_t sink = 0;
    DDRB = 0xFF;
    for (;;) {
        PORTB ^= (uint8_t)(1u << PB5);
        for (int i = 0; i < 100; i++) sink ^= bb_siphash24(key, message, sizeof message);
    }
}
