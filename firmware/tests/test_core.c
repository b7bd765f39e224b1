/* The core's own tests on the host: `make -C firmware test`. The Python tests (tests/test_board.py)
   drive the same source through ctypes with frames built by digi-xbee and by property tests. */
#include <stdio.h>
#include <string.h>

#include "../core/board.h"

static int failures;
#define CHECK(cond) do { if (!(cond)) { printf("FAIL %s:%d: %s\n", __FILE__, __LINE__, #cond); failures++; } } while (0)

static const uint64_t HOST = 0x0013A20040A1B2C3ull;

/* A 0x90 receive packet from `source` carrying a command, unescaped (API 1); its length. */
static size_t receive_frame(uint8_t *out, uint64_t source, uint32_t seq, uint8_t flags, const int16_t m[4]) {
    uint8_t rf[BB_PAYLOAD_LEN] = {0x42, 1, (uint8_t)(seq >> 24), (uint8_t)(seq >> 16), (uint8_t)(seq >> 8),
                                  (uint8_t)seq, flags};
    for (int i = 0; i < 4; i++) {
        rf[7 + 2 * i] = (uint8_t)((uint16_t)m[i] >> 8);
        rf[8 + 2 * i] = (uint8_t)m[i];
    }
    uint16_t crc = bb_crc16(rf, 15);
    rf[15] = (uint8_t)(crc >> 8);
    rf[16] = (uint8_t)crc;
    size_t n = 0, len = 12 + BB_PAYLOAD_LEN;
    out[n++] = 0x7E;
    out[n++] = 0;
    out[n++] = (uint8_t)len;
    out[n++] = 0x90;
    for (int i = 7; i >= 0; i--) out[n++] = (uint8_t)(source >> (8 * i));
    out[n++] = 0xFF;
    out[n++] = 0xFE;
    out[n++] = 0x01;
    memcpy(out + n, rf, sizeof rf);
    n += sizeof rf;
    uint8_t sum = 0;
    for (size_t i = 3; i < n; i++) sum = (uint8_t)(sum + out[i]);
    out[n++] = (uint8_t)(0xFF - sum);
    return n;
}

int main(void) {
    bb_config cfg = {.link = BB_API1, .family = BB_DIGIMESH, .u_max = 1000, .link_timeout_ms = 300,
                     .telemetry_period_ms = 0, .telemetry = true, .host64 = HOST, .host16 = 0xFFFE};
    static bb_board b;
    bb_drive d[4];
    uint8_t frame[64];
    const int16_t m[4] = {600, -400, 0, 1000};

    CHECK(bb_crc16((const uint8_t *)"123456789", 9) == 0x29B1); /* CRC-16/CCITT-FALSE's check value */

    bb_drive full = bb_drive_of(-255, 255), sixty = bb_drive_of(600, 1000), over = bb_drive_of(1500, 1000);
    CHECK(full.counts == 1000 && full.in1 == 0 && full.in2 == 1);
    CHECK(sixty.counts == 600 && sixty.in1 == 1 && sixty.in2 == 0); /* Table B.1 */
    CHECK(over.counts == 1000);

    bb_init(&b, &cfg);
    size_t n = receive_frame(frame, HOST, 5, BB_FLAG_ARMED, m);
    CHECK(bb_feed_bytes(&b, 1000, frame, n) == 1);
    bb_drives(&b, 1000, d);
    CHECK(d[0].counts == 600 && d[0].in1 == 1 && d[1].counts == 400 && d[1].in2 == 1 && d[2].counts == 0);
    bb_drives(&b, 1300, d);
    CHECK(d[3].counts == 1000); /* within the link timeout */
    bb_drives(&b, 1301, d);
    CHECK(d[3].counts == 0); /* past it */

    /* telemetry: a 0x10 to the host, checksummed, carrying seq 5 */
    uint8_t out[128];
    size_t t = bb_take_output(&b, 1001, out, sizeof out);
    CHECK(t == 4 + 14 + BB_TELEMETRY_LEN && out[0] == 0x7E && out[3] == 0x10 && out[4] == 0);
    uint8_t sum = 0;
    for (size_t i = 3; i < t; i++) sum = (uint8_t)(sum + out[i]);
    CHECK(sum == 0xFF);
    CHECK(out[17] == 0x54 && out[26] == 5); /* payload: T, version, ms, seq */
    CHECK(bb_take_output(&b, 1002, out, sizeof out) == 0); /* one per accepted command */

    /* the same seq armed again: stale; a disarm with it: taken */
    CHECK(bb_feed_bytes(&b, 1010, frame, n) == 0 && bb_get_stats(&b)->rejected[BB_REJECT_STALE] == 1);
    n = receive_frame(frame, HOST, 5, 0, m);
    CHECK(bb_feed_bytes(&b, 1020, frame, n) == 1);
    bb_drives(&b, 1020, d);
    CHECK(d[0].counts == 0);

    /* another source */
    n = receive_frame(frame, HOST + 1, 6, BB_FLAG_ARMED, m);
    CHECK(bb_feed_bytes(&b, 1030, frame, n) == 0 && bb_get_stats(&b)->rejected[BB_REJECT_ADDRESS] == 1);

    /* every single bit flip refused */
    n = receive_frame(frame, HOST, 100, BB_FLAG_ARMED, m);
    uint32_t accepted = bb_get_stats(&b)->accepted;
    for (size_t bit = 0; bit < 8 * n; bit++) {
        uint8_t bad[64];
        memcpy(bad, frame, n);
        bad[bit / 8] ^= (uint8_t)(1u << (bit % 8));
        bb_feed_bytes(&b, (uint32_t)(2000 + 10 * bit), bad, n); /* 10 ms apart: a cut frame ends */
    }
    CHECK(bb_get_stats(&b)->accepted == accepted);

    /* a frame cut short, then a whole one after a pause: the whole one is taken */
    n = receive_frame(frame, HOST, 200, BB_FLAG_ARMED, m);
    bb_feed_bytes(&b, 5000, frame, n - 5);
    CHECK(bb_feed_bytes(&b, 5010, frame, n) == 1);

    /* API 2: the same frame escaped, cut by a start byte */
    cfg.link = BB_API2;
    bb_init(&b, &cfg);
    n = receive_frame(frame, HOST, 7, BB_FLAG_ARMED, m);
    uint8_t esc[128];
    size_t e = 0;
    esc[e++] = 0x7E;
    esc[e++] = 0x01; /* a broken frame's start, then a new one */
    esc[e++] = 0x7E;
    for (size_t i = 1; i < n; i++) {
        if (frame[i] == 0x7E || frame[i] == 0x7D || frame[i] == 0x11 || frame[i] == 0x13) {
            esc[e++] = 0x7D;
            esc[e++] = (uint8_t)(frame[i] ^ 0x20);
        } else {
            esc[e++] = frame[i];
        }
    }
    CHECK(e > n + 2); /* the Digi address has bytes to escape */
    CHECK(bb_feed_bytes(&b, 100, esc, e) == 1);

    /* the range sensor: each reading goes out at once in a report with its range section, before any
       command too */
    cfg.link = BB_API1;
    cfg.ultrasonic = true;
    cfg.telemetry_period_ms = 100;
    bb_init(&b, &cfg);
    CHECK(bb_take_output(&b, 10, out, sizeof out) == 0); /* nothing to say yet */
    bb_range_reading(&b, 20, 294); /* 2 inches */
    t = bb_take_output(&b, 21, out, sizeof out);
    CHECK(t == 4 + 14 + BB_TELEMETRY_LEN + BB_RANGE_SECTION_LEN);
    const uint8_t *rf = out + 17;
    CHECK(rf[0] == 0x54 && rf[1] == 4 && rf[16] == 0x08 && rf[17] == BB_SECTION_RANGE); /* a reading, no link */
    CHECK(rf[18] == 0xFF && rf[19] == 0xFF); /* no command taken yet */
    CHECK(rf[20] == 0 && rf[23] == 0 && rf[27] == 20 && rf[28] == 0x01 && rf[29] == 0x26); /* seq 0, 20 ms, 294 us */
    CHECK(bb_crc16(rf, 30) == (uint16_t)((rf[30] << 8) | rf[31]));
    bb_range_reading(&b, 120, 0); /* no pulse came: sent too, counted lost */
    t = bb_take_output(&b, 121, out, sizeof out);
    CHECK(t == 4 + 14 + BB_TELEMETRY_LEN + BB_RANGE_SECTION_LEN && rf[23] == 1 && rf[28] == 0 && rf[29] == 0);
    CHECK(bb_get_stats(&b)->readings == 2 && bb_get_stats(&b)->readings_lost == 1);
    n = receive_frame(frame, HOST, 9, BB_FLAG_ARMED, m);
    CHECK(bb_feed_bytes(&b, 150, frame, n) == 1);
    bb_range_reading(&b, 220, 300);
    t = bb_take_output(&b, 230, out, sizeof out);
    CHECK(rf[18] == 0 && rf[19] == 80 && rf[9] == 9); /* taken 80 ms before, seq 9 */

    /* the battery: once measured, its section follows the range section in every report */
    bb_battery_reading(&b, 3712);
    bb_range_reading(&b, 320, 300);
    t = bb_take_output(&b, 321, out, sizeof out);
    CHECK(t == 4 + 14 + BB_TELEMETRY_LEN + BB_RANGE_SECTION_LEN + BB_BATTERY_SECTION_LEN);
    CHECK(rf[17] == (BB_SECTION_RANGE | BB_SECTION_BATTERY) && rf[30] == 0x0E && rf[31] == 0x80); /* 3712 mV */
    CHECK(bb_crc16(rf, 32) == (uint16_t)((rf[32] << 8) | rf[33]));

    /* the pulse's width across millisecond boundaries of Timer 1 (1000 ticks of 1 us per ms) */
    CHECK(bb_pulse_width_us(7, 900, 9, 100, 1000) == 1200);
    CHECK(bb_pulse_width_us(7, 100, 7, 400, 1000) == 300);
    CHECK(bb_pulse_width_us(7, 400, 7, 100, 1000) == 0); /* out of order */
    CHECK(bb_pulse_width_us(7, 0, 200, 0, 1000) == 0xFFFF); /* saturates */
    CHECK(bb_pulse_width_us(0xFFFFFFFFu, 500, 0, 500, 1000) == 1000); /* the millisecond count wrapped */

    printf("%s: %d failure(s)\n", failures ? "FAILED" : "ok", failures);
    return failures != 0;
}
