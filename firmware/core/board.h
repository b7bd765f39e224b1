/* The blimp board's portable core: the XBee byte stream in, the four motor drives out (PROTOCOL.md).
 *
 * C11, no dynamic memory, no hardware: a board's hardware layer (avr/, stm32f103/) feeds it each byte
 * its UART receives from the XBee with the millisecond it came, asks it for the drives to set, and
 * writes back the bytes it has for the XBee (telemetry). The same file is compiled for the host and is
 * the board of every simulated flight (blimp_core/board.py). */
#ifndef BLIMP_BOARD_H
#define BLIMP_BOARD_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define BB_PWM_RESOLUTION 1000u   /* duty counts of a full period; each board scales to its timer */
#define BB_MAX_FRAME_DATA 100u    /* a longer length field is noise: resynchronise */
#define BB_BYTE_GAP_MS 5u         /* a frame's bytes come back to back: a longer pause cuts it */
#define BB_PAYLOAD_LEN 17u        /* the motor command payload (version 1, unauthenticated) */
#define BB_AUTH_PAYLOAD_LEN 31u   /* the authenticated command (version 2) */
#define BB_PROBE_LEN 2u           /* the host asks for the board's challenge */
#define BB_CHALLENGE_LEN 18u      /* the board's challenge */
#define BB_HELLO_LEN 26u          /* the host's session request, for that challenge */
#define BB_SESSION_LEN 26u        /* the board's confirmation */
#define BB_KEY_LEN 16u            /* SipHash-2-4's key */
#define BB_TELEMETRY_LEN 20u      /* the telemetry payload without a section (PROTOCOL.md 4) */
#define BB_RANGE_SECTION_LEN 12u  /* its range section: the command's age, the reading */
#define BB_BATTERY_SECTION_LEN 2u /* its battery section: the battery's mV */
#define BB_MAC_LEN 8u             /* the MAC after the CRC, in a session of a board with a key */
#define BB_TELEMETRY_MAX (BB_TELEMETRY_LEN + BB_RANGE_SECTION_LEN + BB_BATTERY_SECTION_LEN + BB_MAC_LEN)
#define BB_SECTION_RANGE 0x01u    /* the sections byte: which sections follow it, in this bit order */
#define BB_SECTION_BATTERY 0x02u
#define BB_SECTION_MAC 0x80u      /* a MAC follows the CRC */
#define BB_OUTPUT_CAP 64u         /* the largest frame the board sends (the longest report in a transmit request) */
#define BB_US_PER_INCH 147u       /* the LV-MaxSonar-EZ1's pulse: 147 us per inch of range */

/* What the XBee's UART carries (the module's AP setting). */
enum bb_link { BB_TRANSPARENT = 0, BB_API1 = 1, BB_API2 = 2 };
/* The module's family: which transmit frame carries the telemetry (receive frames of both are read). */
enum bb_family { BB_DIGIMESH = 0 /* 0x10 out; also Zigbee, XBee3 */, BB_802154 = 1 /* 0x00 out */ };

enum bb_reject {
    BB_REJECT_FRAME = 0,  /* bad length or checksum, or cut by a pause */
    BB_REJECT_TYPE,       /* an API frame that is not a receive frame */
    BB_REJECT_ADDRESS,    /* from another source than the host's XBee */
    BB_REJECT_PAYLOAD,    /* length, CRC, magic, version or flags */
    BB_REJECT_STALE,      /* an armed command whose seq is not newer than the last taken */
    BB_REJECT_UNAUTHENTICATED, /* a version 1 command to a board with a key */
    BB_REJECT_MAC,        /* a MAC that does not verify: forged, damaged, or another key */
    BB_REJECT_SESSION,    /* a session this board did not open (an old one, recorded) */
    BB_REJECT_REPLAY,     /* a counter not newer than the last taken in its session */
    BB_REJECT_REASONS
};

#define BB_FLAG_ARMED 0x01u
#define BB_FLAG_ESTOP 0x02u

typedef struct {
    uint16_t counts;  /* of BB_PWM_RESOLUTION, to the bridge's INH */
    uint8_t in1, in2; /* Table B.1: 1/0 forward, 0/1 backward, 0/0 stopped */
} bb_drive;

typedef struct {
    uint32_t seq;
    uint8_t flags;
    int16_t motors[4]; /* M1..M4, command units */
} bb_command;

typedef struct {
    uint8_t link;                 /* enum bb_link */
    uint8_t family;               /* enum bb_family */
    int16_t u_max;                /* full command: 1000 (V2), 255 (prototype) */
    uint16_t link_timeout_ms;     /* no valid command for longer: all motors zero */
    uint16_t telemetry_period_ms; /* at most one telemetry frame per period (0: one per command) */
    bool telemetry;
    uint64_t host64;              /* commands only from this XBee (0: any); telemetry goes to it */
    uint16_t host16;              /* for 16-bit receive frames (0x81): 0xFFFE takes any */
    bool auth;                    /* take only authenticated commands (version 2) of a session */
    uint8_t key[BB_KEY_LEN];      /* this blimp's key (blimp radio provision) */
    uint32_t boot_id;             /* never the same twice (the boards count their boots): sessions unique */
    bool ultrasonic;              /* a range sensor (the prototype's EZ1): its section in every report */
} bb_config;

typedef struct {
    uint32_t accepted;
    uint32_t rejected[BB_REJECT_REASONS];
    uint32_t ignored;    /* status frames of the board's own XBee (0x88, 0x89, 0x8A, 0x8B) */
    uint32_t discarded;  /* bytes outside any frame */
    uint32_t telemetry_sent;
    uint32_t sessions;    /* sessions started (a HELLO to the current challenge) */
    uint32_t readings;    /* range readings taken (bb_range_reading) */
    uint32_t readings_lost; /* of those, without a pulse (width 0) */
} bb_stats;

typedef struct {
    bb_config cfg;
    /* the frame being read, unescaped, from its start byte */
    uint8_t buf[4u + BB_MAX_FRAME_DATA];
    uint16_t n;
    bool escape_next;
    bool any_byte;
    uint32_t last_byte_ms;
    /* the commands */
    bool have_seq, have_command, have_valid;
    /* sessions (auth): the current one, and the challenge the next HELLO must answer */
    bool have_session, have_challenge;
    uint64_t session, challenge;
    uint32_t last_counter, challenges_made;
    uint32_t last_seq;
    uint32_t last_valid_ms;
    bb_command command;
    /* the range sensor's newest reading */
    bool have_reading, reading_due;
    uint32_t reading_seq, reading_ms;
    uint16_t reading_width_us;
    /* the battery's newest measurement (bb_battery_reading) */
    bool have_battery;
    uint16_t battery_mv;
    /* telemetry */
    bool telemetry_due, any_telemetry;
    uint32_t last_telemetry_ms;
    uint8_t out[BB_OUTPUT_CAP * 2u]; /* escaped in API 2: at most twice as long */
    uint8_t out_len;
    /* a PROBE's CHALLENGE waits while another frame (a SESSION confirmation above all) is in `out`: it
       never overwrites one, and a flood of PROBEs makes one challenge per frame the board sends */
    bool challenge_due;
    bb_stats stats;
} bb_board;

void bb_init(bb_board *b, const bb_config *cfg);
/* One byte from the XBee's UART, received at now_ms; true when it completed an accepted command. */
bool bb_feed(bb_board *b, uint32_t now_ms, uint8_t byte);
/* n bytes received at now_ms, one after the other; the number of commands they completed and were taken. */
size_t bb_feed_bytes(bb_board *b, uint32_t now_ms, const uint8_t *data, size_t n);
/* The four drives to set at now_ms (all zero without a fresh, armed command). */
void bb_drives(const bb_board *b, uint32_t now_ms, bb_drive out[4]);
/* Moves the bytes the board has for its XBee (a telemetry frame) into dst; their number. */
size_t bb_take_output(bb_board *b, uint32_t now_ms, uint8_t *dst, size_t cap);
bool bb_link_up(const bb_board *b, uint32_t now_ms);
/* One reading of the range sensor: the width of its pulse in us (0: no pulse came in time), the ranging
   started at sample_ms. Numbered (the first is 0) and sent in the next telemetry frame, at once, raw: the
   host converts, checks and counts (PROTOCOL.md 4.2). */
void bb_range_reading(bb_board *b, uint32_t sample_ms, uint16_t width_us);
/* The battery's voltage in mV, as the hardware layer measured it (its divider and ADC, README.md): from
   then on in every report's battery section (PROTOCOL.md 4). */
void bb_battery_reading(bb_board *b, uint16_t millivolts);
/* A pulse's width in us between two captures of a timer counting `ticks_per_ms` 1-us ticks per
   millisecond (the Fio's Timer 1: CTC, 1000), each given as (millisecond, tick); 0xFFFF at most. */
uint16_t bb_pulse_width_us(uint32_t rise_ms, uint16_t rise_tick, uint32_t fall_ms, uint16_t fall_tick,
                           uint16_t ticks_per_ms);
/* The last command taken (false before the first). */
bool bb_last_command(const bb_board *b, bb_command *out);
/* The newest seq taken (false before the first command): a disarm may repeat an older one. */
bool bb_newest_seq(const bb_board *b, uint32_t *out);
const bb_stats *bb_get_stats(const bb_board *b);
size_t bb_board_size(void);
/* The sizes of the structs a host copies (blimp_core/hw/board.py's ctypes; a test holds them equal). */
size_t bb_config_size(void);
size_t bb_stats_size(void);
size_t bb_command_size(void);
size_t bb_drive_size(void);

/* Helpers, exposed for the tests and the hardware layers. */
uint16_t bb_crc16(const uint8_t *data, size_t n); /* CRC-16/CCITT-FALSE */
uint64_t bb_siphash24(const uint8_t key[BB_KEY_LEN], const uint8_t *data, size_t n); /* SipHash-2-4 */
/* The low 32 bits of the current session (0 without one): what its commands carry. */
uint32_t bb_session_tag(const bb_board *b);
bb_drive bb_drive_of(int16_t command, int16_t u_max); /* Table B.1 */

#endif
