/* The prototype's board: Arduino Fio (ATmega328P, 8 MHz, 3.3 V), its XBee on the hardware UART.
 *
 * The hardware layer only: bytes from the XBee (RX interrupt, each with its millisecond) go to the
 * portable core (core/board.c), which says what the four motor bridges get; this file sets the PWM
 * and direction pins and sends the core's telemetry back. Pins (README.md):
 *   PWM (INH):  M1 OC0A PD6 (D6), M2 OC0B PD5 (D5), M3 OC2A PB3 (D11), M4 OC2B PD3 (D3)
 *   IN1:        M1..M4 PC0..PC3 (A0..A3)
 *   IN2:        M1 PD2 (D2), M2 PD4 (D4), M3 PD7 (D7), M4 PB4 (D12)
 *   link LED:   PB5 (D13), on while the core's link is up
 *   XBee UART:  PD0 RX, PD1 TX at BLIMP_BAUD (38400: 0.2 % off at 8 MHz with U2X; 57600 and 115200
 *               are 2.1 % and 3.5 % off, too much for a reliable link)
 *   EZ1 range:  PB0 (ICP1, D8) <- its PW pin; PB1 (D9) -> its RX pin (a reading every 100 ms)
 *   battery:    ADC7 (A7) <- the 1S LiPo through 33k (to the cell) / 10k (to ground): 4.2 V -> 0.98 V,
 *               against the internal 1.1 V reference (not AVcc: below ~3.5 V the regulator drops out and
 *               AVcc would sink with the cell, reading it high); every 100 ms
 * Timer 1 counts microseconds (CTC at 1000) and gives the milliseconds; timers 0 and 2 make the PWM
 * (fast PWM, 8 MHz / 8 / 256 = 3.9 kHz).
 *
 * The LV-MaxSonar-EZ1 (thesis 2.5) is read on its pulse-width output, not its analog one: the pulse is
 * 147 us per inch, and Timer 1's input capture times its edges to the microsecond in hardware (0.007 of
 * an inch), whatever the loop is doing; the analog output is Vcc / 512 per inch, 2 ADC counts per inch on
 * the Fio's 3.3 V, and the motors' PWM on the same supply moves it by counts. Held low, the sensor's RX
 * stops it ranging; each 100 ms the board raises RX for 30 us: one reading, its pulse's rising edge when
 * the sound leaves (the reading's time), its falling edge at the echo. A reading whose pulse has not
 * ended by the next trigger is reported lost (width 0). The width goes to the host raw (PROTOCOL.md 4.2). */
#include <avr/eeprom.h>
#include <avr/interrupt.h>
#include <avr/io.h>
#include <stdint.h>
#include <util/delay.h>

#include "../core/board.h"

#ifndef F_CPU
#define F_CPU 8000000UL
#endif
#ifndef BLIMP_BAUD
#define BLIMP_BAUD 38400UL
#endif
#ifndef BLIMP_LINK
#define BLIMP_LINK BB_API1 /* the blimp's XBee: AP = 1 (BB_API2, BB_TRANSPARENT) */
#endif
#ifndef BLIMP_FAMILY
#define BLIMP_FAMILY BB_DIGIMESH
#endif
#ifndef BLIMP_HOST64
#define BLIMP_HOST64 0x0ULL /* commands only from this XBee (SH:SL of the host's module); 0 takes any */
#endif
#ifndef BLIMP_U_MAX
#define BLIMP_U_MAX 255 /* the prototype's command range */
#endif
#ifndef BLIMP_LINK_TIMEOUT_MS
#define BLIMP_LINK_TIMEOUT_MS 300
#endif
#ifndef BLIMP_ULTRASONIC
#define BLIMP_ULTRASONIC 1 /* the EZ1 on PB0/PB1 (0: no range sensor, telemetry version 1) */
#endif
#ifndef BLIMP_BATTERY
#define BLIMP_BATTERY 1 /* the divider on ADC7 is fitted (0: none, no battery section in the reports) */
#endif
#ifndef BLIMP_VREF_MV
#define BLIMP_VREF_MV 1100u /* the part's bandgap (1.0-1.2 V): measure it once and set it, README.md */
#endif
#define DIVIDER_TOTAL 43u /* kilohms, 33 + 10 */
#define DIVIDER_LOW 10u
#define RANGE_PERIOD_MS 100u /* 10 Hz, the thesis's rate (the EZ1 can range every 49 ms) */
#define BATTERY_PERIOD_MS 100u
/* BLIMP_KEY: the blimp's radio key as 16 comma-separated bytes (`make KEY=<key file>` defines it from the file);
   with it, only authenticated commands of a session are taken (PROTOCOL.md 3.2) */

#define RX_SIZE 64u /* bytes: 16 ms at 38400 baud */
#define TX_SIZE 200u /* room for one whole frame (escaped: up to 2 x BB_OUTPUT_CAP) and more */

static volatile uint32_t ms;
static volatile uint8_t rx_byte[RX_SIZE];
static volatile uint16_t rx_ms[RX_SIZE];
static volatile uint8_t rx_head, rx_tail;
static volatile uint8_t tx_buf[TX_SIZE];
static volatile uint8_t tx_head, tx_tail;
static bb_board board;

ISR(TIMER1_COMPA_vect) { ms++; }

/* The EZ1's pulse, timed by Timer 1's input capture on PB0 (the edges' microseconds in hardware). */
static volatile uint32_t rise_ms, fall_ms;
static volatile uint16_t rise_tick, fall_tick;
static volatile uint8_t pulse_edges; /* 0 waiting for the rise, 1 for the fall, 2 a whole pulse */

ISR(TIMER1_CAPT_vect) {
    uint16_t tick = ICR1;
    uint32_t at = ms;
    if ((TIFR1 & (1u << OCF1A)) && tick < 500u) at++; /* captured after the wrap, before its interrupt ran */
    if (pulse_edges == 0) {
        rise_ms = at;
        rise_tick = tick;
        pulse_edges = 1;
        TCCR1B = (uint8_t)(TCCR1B & ~(1u << ICES1)); /* now the falling edge */
    } else if (pulse_edges == 1) {
        fall_ms = at;
        fall_tick = tick;
        pulse_edges = 2;
        TCCR1B = (uint8_t)(TCCR1B | (1u << ICES1));
    }
    TIFR1 = (uint8_t)(1u << ICF1); /* the edge change may have set the flag again */
}

ISR(USART_RX_vect) {
    uint8_t c = UDR0;
    uint8_t next = (uint8_t)((rx_head + 1u) % RX_SIZE);
    if (next != rx_tail) { /* full: the byte is lost, and the core sees a broken frame */
        rx_byte[rx_head] = c;
        rx_ms[rx_head] = (uint16_t)ms;
        rx_head = next;
    }
}

ISR(USART_UDRE_vect) {
    if (tx_head == tx_tail) {
        UCSR0B = (uint8_t)(UCSR0B & ~(1u << UDRIE0));
        return;
    }
    UDR0 = tx_buf[tx_tail];
    tx_tail = (uint8_t)((tx_tail + 1u) % TX_SIZE);
}

static uint32_t millis(void) {
    uint8_t sreg = SREG;
    cli();
    uint32_t now = ms;
    SREG = sreg;
    return now;
}

static uint8_t tx_free(void) {
    return (uint8_t)((tx_tail + TX_SIZE - tx_head - 1u) % TX_SIZE);
}

static void send(const uint8_t *data, size_t n) { /* only called with room for all of it */
    for (size_t i = 0; i < n; i++) {
        tx_buf[tx_head] = data[i];
        tx_head = (uint8_t)((tx_head + 1u) % TX_SIZE);
    }
    if (n) UCSR0B = (uint8_t)(UCSR0B | (1u << UDRIE0));
}

static void set_pin(volatile uint8_t *port, uint8_t bit, uint8_t on) {
    if (on) *port = (uint8_t)(*port | (1u << bit));
    else *port = (uint8_t)(*port & ~(1u << bit));
}

/* A duty of counts / BB_PWM_RESOLUTION on an 8-bit timer; 0 disconnects the pin (fast PWM at OCR = 0
   would still give a one-count pulse each period). */
static void set_duty(volatile uint8_t *ocr, volatile uint8_t *tccr, uint8_t com_bit, uint16_t counts) {
    uint8_t value = (uint8_t)(((uint32_t)counts * 255u + BB_PWM_RESOLUTION / 2u) / BB_PWM_RESOLUTION);
    *ocr = value;
    set_pin(tccr, com_bit, value != 0);
}

static void apply(const bb_drive d[4]) {
    set_duty(&OCR0A, &TCCR0A, COM0A1, d[0].counts);
    set_duty(&OCR0B, &TCCR0A, COM0B1, d[1].counts);
    set_duty(&OCR2A, &TCCR2A, COM2A1, d[2].counts);
    set_duty(&OCR2B, &TCCR2A, COM2B1, d[3].counts);
    for (uint8_t i = 0; i < 4; i++) set_pin(&PORTC, i, d[i].in1);
    set_pin(&PORTD, PD2, d[0].in2);
    set_pin(&PORTD, PD4, d[1].in2);
    set_pin(&PORTD, PD7, d[2].in2);
    set_pin(&PORTB, PB4, d[3].in2);
}

static void init_hardware(void) {
    /* outputs, all low: PWM pins, directions, LED */
    DDRD = (uint8_t)((1u << PD6) | (1u << PD5) | (1u << PD3) | (1u << PD2) | (1u << PD4) | (1u << PD7) |
                     (1u << PD1));
    DDRB = (uint8_t)((1u << PB1) | (1u << PB3) | (1u << PB4) | (1u << PB5)); /* PB0 (ICP1) an input */
    DDRC = 0x0F;
    PORTB = PORTC = 0;
    PORTD = 0;
    /* timer 1: CTC at OCR1A, clock / 8 = 1 MHz: an interrupt every millisecond */
    TCCR1A = 0;
    TCCR1B = (uint8_t)((1u << WGM12) | (1u << CS11) | (1u << ICNC1) | (1u << ICES1)); /* capture: rising, filtered */
    OCR1A = 999;
    TIMSK1 = (uint8_t)((1u << OCIE1A) | (BLIMP_ULTRASONIC ? (1u << ICIE1) : 0u));
    /* timers 0 and 2: fast PWM, clock / 8; the output pins connect when a duty is set */
    TCCR0A = (uint8_t)((1u << WGM01) | (1u << WGM00));
    TCCR0B = (uint8_t)(1u << CS01);
    TCCR2A = (uint8_t)((1u << WGM21) | (1u << WGM20));
    TCCR2B = (uint8_t)(1u << CS21);
    /* the ADC: ADC7 against the internal 1.1 V reference, clock / 64 = 125 kHz */
    ADMUX = (uint8_t)((1u << REFS1) | (1u << REFS0) | 7u);
    ADCSRA = (uint8_t)((BLIMP_BATTERY ? (1u << ADEN) : 0u) | (1u << ADPS2) | (1u << ADPS1));
    /* the XBee's UART: 8N1, double speed */
    UCSR0A = (uint8_t)(1u << U2X0);
    UBRR0 = (uint16_t)(F_CPU / (8UL * BLIMP_BAUD) - 1UL);
    UCSR0C = (uint8_t)((1u << UCSZ01) | (1u << UCSZ00));
    UCSR0B = (uint8_t)((1u << RXEN0) | (1u << TXEN0) | (1u << RXCIE0));
}

static uint32_t EEMEM boot_count; /* one more at each boot: no two boots open the same sessions */

static uint32_t next_boot_id(void) {
    uint32_t id = eeprom_read_dword(&boot_count) + 1u;
    eeprom_update_dword(&boot_count, id);
    return id;
}

/* The EZ1's reading cycle: its pulse, once it has ended, to the core; at each trigger time a pulse that
   has not ended is a lost reading, and a new one is asked for. */
static void range_step(uint32_t *triggered, bool *ranging) {
    uint32_t now = millis();
    if (*ranging && pulse_edges == 2) {
        uint8_t sreg = SREG;
        cli();
        uint32_t r_ms = rise_ms, f_ms = fall_ms;
        uint16_t r_tick = rise_tick, f_tick = fall_tick;
        SREG = sreg;
        bb_range_reading(&board, r_ms, bb_pulse_width_us(r_ms, r_tick, f_ms, f_tick, 1000u));
        *ranging = false;
    }
    if ((uint32_t)(now - *triggered) < RANGE_PERIOD_MS) return;
    if (*ranging) bb_range_reading(&board, *triggered, 0); /* no whole pulse within the period: lost */
    *triggered = now;
    uint8_t sreg = SREG;
    cli();
    pulse_edges = 0;
    TCCR1B = (uint8_t)(TCCR1B | (1u << ICES1));
    TIFR1 = (uint8_t)(1u << ICF1);
    SREG = sreg;
    PORTB = (uint8_t)(PORTB | (1u << PB1)); /* RX high for 30 us (20 us or more): one reading */
    _delay_us(30);
    PORTB = (uint8_t)(PORTB & ~(1u << PB1));
    *ranging = true;
}

/* The battery: a conversion started every BATTERY_PERIOD_MS, its result in mV of the cell to the core. */
static void battery_step(uint32_t *started, bool *converting) {
    uint32_t now = millis();
    if (*converting && !(ADCSRA & (1u << ADSC))) {
        uint32_t raw = ADC;
        bb_battery_reading(&board, (uint16_t)(raw * BLIMP_VREF_MV * DIVIDER_TOTAL / (1024u * DIVIDER_LOW)));
        *converting = false;
    }
    if (*converting || (uint32_t)(now - *started) < BATTERY_PERIOD_MS) return;
    *started = now;
    ADCSRA = (uint8_t)(ADCSRA | (1u << ADSC));
    *converting = true;
}

int main(void) {
    static bb_config config = {
        .link = BLIMP_LINK, .family = BLIMP_FAMILY, .u_max = BLIMP_U_MAX,
        .link_timeout_ms = BLIMP_LINK_TIMEOUT_MS, .telemetry_period_ms = 100, .telemetry = true,
        .host64 = BLIMP_HOST64, .host16 = 0xFFFE, .ultrasonic = BLIMP_ULTRASONIC,
#ifdef BLIMP_KEY
        .auth = true, .key = {BLIMP_KEY},
#endif
    };
    config.boot_id = next_boot_id();
    bb_drive drives[4];
    uint8_t out[BB_OUTPUT_CAP * 2u];
    init_hardware();
    bb_init(&board, &config);
    sei();
    uint32_t triggered = 0, measured = 0;
    bool ranging = false, converting = false;
    for (;;) {
        if (BLIMP_ULTRASONIC) range_step(&triggered, &ranging);
        if (BLIMP_BATTERY) battery_step(&measured, &converting);
        while (rx_tail != rx_head) {
            uint8_t c = rx_byte[rx_tail];
            uint16_t at = rx_ms[rx_tail];
            rx_tail = (uint8_t)((rx_tail + 1u) % RX_SIZE);
            uint32_t now = millis();
            bb_feed(&board, now - (uint16_t)((uint16_t)now - at), c); /* the millisecond it came */
        }
        uint32_t now = millis();
        bb_drives(&board, now, drives);
        apply(drives);
        set_pin(&PORTB, PB5, bb_link_up(&board, now));
        if (tx_free() >= sizeof out) /* never wait for the UART: the loop keeps the drives current */
            send(out, bb_take_output(&board, now, out, sizeof out));
    }
}
