/* Runs the real Fio image (build/avr/blimp-fio.elf) in simavr, its UART 0 on a pseudo-terminal, paced
 * to the wall clock, and reports what the firmware sets on its motor pins.
 *
 *   blimp-avr-sim FIRMWARE.elf LINK_PATH [PULSE_US [CELL_MV]]
 *
 * PULSE_US: an LV-MaxSonar-EZ1 on PB0 (ICP1) and PB1 (its RX): each time the firmware raises PB1 the
 * sensor answers with a pulse of PULSE_US microseconds on the capture input, 100 us later (147 us per
 * inch); 0 or none: no sensor (no pulse ever comes). CELL_MV: the LiPo's voltage, through the board's
 * 33k / 10k divider on ADC7 (avr/main.c): CELL_MV x 10 / 43 mV on the pin; none: 0 V.
 *
 * LINK_PATH becomes a symlink to the pty's slave (what the XBee's side opens). Standard output gets one
 * line per change of the PWM and direction registers, and one per burst of bytes taken from the pty:
 *   pins <us> <OCR0A> <OCR0B> <OCR2A> <OCR2B> <TCCR0A> <TCCR2A> <PORTB> <PORTC> <PORTD>
 *   in <us> <bytes>
 * where <us> is the AVR's own time (its cycles at 8 MHz). It ends when its standard input closes.
 * Bytes go into the UART one per byte time of the line's baud rate (a cycle timer), never while simavr
 * says its input FIFO is full (XOFF). Written for simavr 1.6 (Debian's libsimavr-dev). */
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <avr_adc.h>
#include <avr_ioport.h>
#include <avr_timer.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_cycle_timers.h>
#include <sim_elf.h>
#include <sim_irq.h>

#define F_CPU 8000000u
#define BAUD 38400u
/* ATmega328P data-space addresses (I/O register + 0x20) */
enum { PORTB = 0x25, PORTC = 0x28, PORTD = 0x2B, TCCR0A = 0x44, OCR0A = 0x47, OCR0B = 0x48,
       TCCR2A = 0xB0, OCR2A = 0xB3, OCR2B = 0xB4 };
static const int REPORTED[] = {OCR0A, OCR0B, OCR2A, OCR2B, TCCR0A, TCCR2A, PORTB, PORTC, PORTD};
#define NREPORTED (sizeof REPORTED / sizeof REPORTED[0])

static int master = -1;
static avr_t *sim;
static avr_irq_t *capture; /* Timer 1's input capture (the ICP1 pin) */
static avr_cycle_count_t pulse_cycles;
static int xoff;

static void on_output(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq; (void)param;
    uint8_t c = (uint8_t)value;
    if (write(master, &c, 1) != 1) { /* nobody on the other side yet: the byte is lost, as on a wire */ }
}

static void on_xon(struct avr_irq_t *irq, uint32_t value, void *param) { (void)irq; (void)value; (void)param; xoff = 0; }
static void on_xoff(struct avr_irq_t *irq, uint32_t value, void *param) { (void)irq; (void)value; (void)param; xoff = 1; }

static avr_irq_t *input;
static avr_cycle_count_t cycles_per_byte;
static int taken; /* bytes put into the UART since the last report */

/* A cycle timer, once a byte time: the next byte from the pty into the UART (none while XOFF). */
static avr_cycle_count_t pump(struct avr_t *avr, avr_cycle_count_t when, void *param) {
    (void)avr; (void)param;
    uint8_t c;
    if (!xoff && read(master, &c, 1) == 1) {
        avr_raise_irq(input, c);
        taken++;
    }
    return when + cycles_per_byte;
}

/* The EZ1: RX raised -> its pulse on the capture input, 100 us later, PULSE_US long. */
static avr_cycle_count_t pulse_end(struct avr_t *avr, avr_cycle_count_t when, void *param) {
    (void)avr; (void)when; (void)param;
    avr_raise_irq(capture, 0);
    return 0;
}

static avr_cycle_count_t pulse_start(struct avr_t *avr, avr_cycle_count_t when, void *param) {
    (void)when; (void)param;
    avr_raise_irq(capture, 1);
    avr_cycle_timer_register(avr, pulse_cycles, pulse_end, NULL);
    return 0;
}

static void on_trigger(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)param;
    if (value && !irq->value) /* RX's rising edge: one reading */
        avr_cycle_timer_register(sim, (avr_cycle_count_t)F_CPU / 10000u, pulse_start, NULL);
}

static uint64_t wall_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec;
}

int main(int argc, char **argv) {
    if (argc < 3 || argc > 5) {
        fprintf(stderr, "usage: %s FIRMWARE.elf LINK_PATH [PULSE_US [CELL_MV]]\n", argv[0]);
        return 2;
    }
    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(argv[1], &fw) != 0) {
        fprintf(stderr, "cannot read %s\n", argv[1]);
        return 2;
    }
    strcpy(fw.mmcu, "atmega328p");
    fw.frequency = F_CPU;
    avr_t *avr = avr_make_mcu_by_name(fw.mmcu);
    if (!avr) {
        fprintf(stderr, "simavr does not know the %s\n", fw.mmcu);
        return 2;
    }
    avr_init(avr);
    avr_load_firmware(avr, &fw);
    sim = avr;
    unsigned long pulse_us = argc >= 4 ? strtoul(argv[3], NULL, 10) : 0;
    unsigned long cell_mv = argc == 5 ? strtoul(argv[4], NULL, 10) : 0;
    avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC7), (uint32_t)(cell_mv * 10u / 43u));
    if (pulse_us) {
        pulse_cycles = (avr_cycle_count_t)pulse_us * (F_CPU / 1000000u);
        capture = avr_io_getirq(avr, AVR_IOCTL_TIMER_GETIRQ('1'), TIMER_IRQ_IN_ICP);
        avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 1), on_trigger, NULL);
    }

    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)AVR_UART_FLAG_STDIO; /* binary, not lines on the console */
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), on_output, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), on_xon, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), on_xoff, NULL);
    input = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);

    master = posix_openpt(O_RDWR | O_NOCTTY);
    if (master < 0 || grantpt(master) || unlockpt(master)) {
        perror("pty");
        return 2;
    }
    const char *slave_name = ptsname(master);
    int slave = open(slave_name, O_RDWR | O_NOCTTY); /* held open: the master never reads EIO */
    struct termios raw;
    tcgetattr(slave, &raw);
    cfmakeraw(&raw);
    tcsetattr(slave, TCSANOW, &raw);
    fcntl(master, F_SETFL, O_NONBLOCK);
    char tmp[4096];
    snprintf(tmp, sizeof tmp, "%s.new", argv[2]);
    unlink(tmp);
    if (symlink(slave_name, tmp) || rename(tmp, argv[2])) {
        perror("link");
        return 2;
    }
    printf("ready %s\n", slave_name);
    fflush(stdout);

    cycles_per_byte = (avr_cycle_count_t)F_CPU * 10u / BAUD; /* 8N1: ten bits a byte */
    avr_cycle_timer_register(avr, cycles_per_byte, pump, NULL);
    const avr_cycle_count_t slice = F_CPU / 2000u; /* 0.5 ms of AVR time between looks at the world */
    avr_cycle_count_t next_look = 0;
    uint8_t seen[NREPORTED];
    memset(seen, 0xFF, sizeof seen);
    uint64_t start = wall_ns();
    for (;;) {
        int state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) {
            fprintf(stderr, "the AVR stopped (state %d)\n", state);
            return 1;
        }
        if (avr->cycle < next_look) continue;
        next_look = avr->cycle + slice;
        uint64_t avr_ns = (uint64_t)avr->cycle * 1000u / (F_CPU / 1000000u);
        uint64_t us = avr_ns / 1000u;
        /* pace: the AVR's time never runs ahead of the wall's */
        uint64_t wall = wall_ns() - start;
        if (avr_ns > wall) {
            struct timespec nap = {0, (long)(avr_ns - wall)};
            nanosleep(&nap, NULL);
        }
        if (taken) printf("in %llu %d\n", (unsigned long long)us, taken);
        /* the pins the firmware set */
        int changed = 0;
        for (size_t i = 0; i < NREPORTED; i++) {
            uint8_t v = avr->data[REPORTED[i]];
            if (v != seen[i]) { seen[i] = v; changed = 1; }
        }
        if (changed) {
            printf("pins %llu", (unsigned long long)us);
            for (size_t i = 0; i < NREPORTED; i++) printf(" %u", seen[i]);
            printf("\n");
        }
        if (taken || changed) fflush(stdout);
        taken = 0;
        struct pollfd in = {STDIN_FILENO, POLLIN, 0};
        if (poll(&in, 1, 0) > 0) { /* stdin closed (or spoke): stop */
            char c;
            if (read(STDIN_FILENO, &c, 1) <= 0) break;
        }
    }
    unlink(argv[2]);
    close(slave);
    return 0;
}
