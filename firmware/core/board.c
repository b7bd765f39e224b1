/* The blimp board's portable core (board.h, PROTOCOL.md). */
#include "board.h"

#include <string.h>

enum {
    START = 0x7E, ESCAPE = 0x7D, XON = 0x11, XOFF = 0x13,
    RX64 = 0x80, RX16 = 0x81, RECEIVE_PACKET = 0x90,
    TX64 = 0x00, TRANSMIT_REQUEST = 0x10,
    AT_RESPONSE = 0x88, TX_STATUS_802154 = 0x89, MODEM_STATUS = 0x8A, TRANSMIT_STATUS = 0x8B,
    MAGIC = 0x42, PAYLOAD_VERSION = 1, TELEMETRY_MAGIC = 0x54, TELEMETRY_VERSION = 1,
};

static uint32_t be32(const uint8_t *p) {
    return ((uint32_t)p[0] << 24) | ((uint32_t)p[1] << 16) | ((uint32_t)p[2] << 8) | p[3];
}

static uint64_t be64(const uint8_t *p) { return ((uint64_t)be32(p) << 32) | be32(p + 4); }

static void put32(uint8_t *p, uint32_t v) {
    p[0] = (uint8_t)(v >> 24); p[1] = (uint8_t)(v >> 16); p[2] = (uint8_t)(v >> 8); p[3] = (uint8_t)v;
}

uint16_t bb_crc16(const uint8_t *data, size_t n) {
    uint16_t crc = 0xFFFF;
    for (size_t i = 0; i < n; i++) {
        crc ^= (uint16_t)((uint16_t)data[i] << 8);
        for (int bit = 0; bit < 8; bit++)
            crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
    }
    return crc;
}

bb_drive bb_drive_of(int16_t command, int16_t u_max) {
    bb_drive d = {0, 0, 0};
    if (command == 0 || u_max <= 0) return d;
    uint32_t magnitude = command < 0 ? (uint32_t)(-(int32_t)command) : (uint32_t)command;
    if (magnitude > (uint32_t)u_max) magnitude = (uint32_t)u_max;
    /* rounded half up: exact for u_max 1000, and 255 never gives a half */
    d.counts = (uint16_t)((2u * magnitude * BB_PWM_RESOLUTION + (uint32_t)u_max) / (2u * (uint32_t)u_max));
    d.in1 = command > 0;
    d.in2 = command < 0;
    return d;
}

void bb_init(bb_board *b, const bb_config *cfg) {
    memset(b, 0, sizeof *b);
    b->cfg = *cfg;
}

size_t bb_board_size(void) { return sizeof(bb_board); }

const bb_stats *bb_get_stats(const bb_board *b) { return &b->stats; }

bool bb_link_up(const bb_board *b, uint32_t now_ms) {
    return b->have_valid && (uint32_t)(now_ms - b->last_valid_ms) <= b->cfg.link_timeout_ms;
}

bool bb_last_command(const bb_board *b, bb_command *out) {
    if (!b->have_command) return false;
    *out = b->command;
    return true;
}

bool bb_newest_seq(const bb_board *b, uint32_t *out) {
    if (!b->have_seq) return false;
    *out = b->last_seq;
    return true;
}

void bb_drives(const bb_board *b, uint32_t now_ms, bb_drive out[4]) {
    bool on = b->have_command && bb_link_up(b, now_ms) && (b->command.flags & BB_FLAG_ARMED) &&
              !(b->command.flags & BB_FLAG_ESTOP);
    for (int i = 0; i < 4; i++) {
        bb_drive zero = {0, 0, 0};
        out[i] = on ? bb_drive_of(b->command.motors[i], b->cfg.u_max) : zero;
    }
}

static bool reject(bb_board *b, enum bb_reject why) {
    b->stats.rejected[why]++;
    return false;
}

/* The command payload: 'B' | version | seq u32 | flags | M1..M4 int16 | CRC-16 (all big-endian). */
static bool take_payload(bb_board *b, uint32_t now_ms, const uint8_t *rf, size_t n) {
    if (n != BB_PAYLOAD_LEN) return reject(b, BB_REJECT_PAYLOAD);
    if (bb_crc16(rf, n - 2) != (uint16_t)((rf[n - 2] << 8) | rf[n - 1])) return reject(b, BB_REJECT_PAYLOAD);
    if (rf[0] != MAGIC || rf[1] != PAYLOAD_VERSION) return reject(b, BB_REJECT_PAYLOAD);
    uint8_t flags = rf[6];
    if (flags & (uint8_t)~(BB_FLAG_ARMED | BB_FLAG_ESTOP)) return reject(b, BB_REJECT_PAYLOAD);
    uint32_t seq = be32(rf + 2);
    if (b->have_seq && seq <= b->last_seq) {
        /* an old command must not drive the motors, but a disarm or estop may always stop them
           (the host's failsafe repeats its last seq) */
        if ((flags & BB_FLAG_ARMED) && !(flags & BB_FLAG_ESTOP)) return reject(b, BB_REJECT_STALE);
    } else {
        b->last_seq = seq;
        b->have_seq = true;
    }
    b->command.seq = seq;
    b->command.flags = flags;
    for (int i = 0; i < 4; i++)
        b->command.motors[i] = (int16_t)(uint16_t)((rf[7 + 2 * i] << 8) | rf[8 + 2 * i]);
    b->have_command = true;
    b->have_valid = true;
    b->last_valid_ms = now_ms;
    b->stats.accepted++;
    b->telemetry_due = b->cfg.telemetry;
    return true;
}

/* One whole, checksummed frame's data: a receive frame of the XBee's family, or (transparent) the payload. */
static bool take_frame(bb_board *b, uint32_t now_ms, const uint8_t *data, size_t n) {
    if (b->cfg.link == BB_TRANSPARENT) return take_payload(b, now_ms, data, n);
    switch (data[0]) {
    case RECEIVE_PACKET: /* 90 | src64 | src16 | options | data */
    case RX64:           /* 80 | src64 | rssi | options | data */
        if (n < (data[0] == RECEIVE_PACKET ? 12u : 11u)) return reject(b, BB_REJECT_FRAME);
        if (b->cfg.host64 && be64(data + 1) != b->cfg.host64) return reject(b, BB_REJECT_ADDRESS);
        return data[0] == RECEIVE_PACKET ? take_payload(b, now_ms, data + 12, n - 12)
                                         : take_payload(b, now_ms, data + 11, n - 11);
    case RX16: /* 81 | src16 | rssi | options | data: a 64-bit host address cannot be checked on it */
        if (n < 5u) return reject(b, BB_REJECT_FRAME);
        if (b->cfg.host16 == 0xFFFEu ? b->cfg.host64 != 0
                                     : (uint16_t)((data[1] << 8) | data[2]) != b->cfg.host16)
            return reject(b, BB_REJECT_ADDRESS);
        return take_payload(b, now_ms, data + 5, n - 5);
    case AT_RESPONSE: case TX_STATUS_802154: case MODEM_STATUS: case TRANSMIT_STATUS:
        b->stats.ignored++; /* the board's own XBee speaking: nothing to drive */
        return false;
    default:
        return reject(b, BB_REJECT_TYPE);
    }
}

/* The candidate frame in buf failed: drop it; in API 1 and transparent mode a 0x7E inside it may be
   the start of the next frame (only API 2 escapes it), so the scan goes on from there. */
static void resync(bb_board *b) {
    b->stats.rejected[BB_REJECT_FRAME]++;
    uint16_t from = 0;
    if (b->cfg.link != BB_API2) {
        for (uint16_t i = 1; i < b->n; i++)
            if (b->buf[i] == START) { from = i; break; }
    }
    if (from) {
        memmove(b->buf, b->buf + from, (size_t)(b->n - from));
        b->n = (uint16_t)(b->n - from);
    } else {
        b->n = 0;
    }
    b->escape_next = false;
}

static bool scan(bb_board *b, uint32_t now_ms) {
    bool accepted = false;
    while (b->n >= 3) {
        uint16_t length = (uint16_t)((b->buf[1] << 8) | b->buf[2]);
        if (length == 0 || length > BB_MAX_FRAME_DATA) { resync(b); continue; }
        if (b->n < length + 4u) break;
        uint8_t sum = 0;
        for (uint16_t i = 3; i < length + 4u; i++) sum = (uint8_t)(sum + b->buf[i]);
        if (sum != 0xFF) { resync(b); continue; } /* data + checksum add up to 0xFF */
        accepted = take_frame(b, now_ms, b->buf + 3, length) || accepted;
        b->n = 0;
    }
    return accepted;
}

bool bb_feed(bb_board *b, uint32_t now_ms, uint8_t byte) {
    if (b->n > 0 && b->any_byte && (uint32_t)(now_ms - b->last_byte_ms) > BB_BYTE_GAP_MS) {
        b->stats.rejected[BB_REJECT_FRAME]++; /* a frame cut short: its rest never came */
        b->n = 0;
        b->escape_next = false;
    }
    b->any_byte = true;
    b->last_byte_ms = now_ms;
    if (b->cfg.link == BB_API2) {
        if (byte == START) { /* never inside a frame in API 2: a new one begins */
            if (b->n > 0) b->stats.rejected[BB_REJECT_FRAME]++;
            b->buf[0] = START;
            b->n = 1;
            b->escape_next = false;
            return false;
        }
        if (b->n == 0) { b->stats.discarded++; return false; }
        if (byte == ESCAPE && !b->escape_next) { b->escape_next = true; return false; }
        if (b->escape_next) { byte ^= 0x20; b->escape_next = false; }
    } else if (b->n == 0 && byte != START) {
        b->stats.discarded++;
        return false;
    }
    b->buf[b->n++] = byte;
    return scan(b, now_ms);
}

size_t bb_feed_bytes(bb_board *b, uint32_t now_ms, const uint8_t *data, size_t n) {
    size_t accepted = 0;
    for (size_t i = 0; i < n; i++) accepted += bb_feed(b, now_ms, data[i]);
    return accepted;
}

/* The telemetry payload: 'T' | version | board ms u32 | last seq u32 | accepted u32 | rejected u16
   (saturating) | status (bit 0 link up, bit 1 armed, bit 2 estop) | CRC-16. */
static size_t telemetry_payload(const bb_board *b, uint32_t now_ms, uint8_t *p) {
    uint32_t rejected = 0;
    for (int i = 0; i < BB_REJECT_REASONS; i++) rejected += b->stats.rejected[i];
    p[0] = TELEMETRY_MAGIC;
    p[1] = TELEMETRY_VERSION;
    put32(p + 2, now_ms);
    put32(p + 6, b->last_seq);
    put32(p + 10, b->stats.accepted);
    p[14] = (uint8_t)((rejected > 0xFFFFu ? 0xFFFFu : rejected) >> 8);
    p[15] = (uint8_t)(rejected > 0xFFFFu ? 0xFFu : rejected);
    p[16] = (uint8_t)((bb_link_up(b, now_ms) ? 1u : 0u) | ((b->command.flags & BB_FLAG_ARMED) ? 2u : 0u) |
                      ((b->command.flags & BB_FLAG_ESTOP) ? 4u : 0u));
    uint16_t crc = bb_crc16(p, 17);
    p[17] = (uint8_t)(crc >> 8);
    p[18] = (uint8_t)crc;
    return BB_TELEMETRY_LEN;
}

/* 7E | length | data | checksum, escaped after the start byte in API 2. */
static void frame_out(bb_board *b, const uint8_t *data, size_t n) {
    uint8_t raw[BB_OUTPUT_CAP];
    raw[0] = START;
    raw[1] = (uint8_t)(n >> 8);
    raw[2] = (uint8_t)n;
    uint8_t sum = 0;
    for (size_t i = 0; i < n; i++) { raw[3 + i] = data[i]; sum = (uint8_t)(sum + data[i]); }
    raw[3 + n] = (uint8_t)(0xFF - sum);
    size_t len = 0;
    b->out[len++] = START;
    for (size_t i = 1; i < n + 4; i++) {
        uint8_t c = raw[i];
        if (b->cfg.link == BB_API2 && (c == START || c == ESCAPE || c == XON || c == XOFF)) {
            b->out[len++] = ESCAPE;
            c ^= 0x20;
        }
        b->out[len++] = c;
    }
    b->out_len = (uint8_t)len;
}

size_t bb_take_output(bb_board *b, uint32_t now_ms, uint8_t *dst, size_t cap) {
    if (b->out_len == 0 && b->telemetry_due &&
        (!b->any_telemetry || b->cfg.telemetry_period_ms == 0 ||
         (uint32_t)(now_ms - b->last_telemetry_ms) >= b->cfg.telemetry_period_ms)) {
        uint8_t data[BB_OUTPUT_CAP - 4];
        size_t n = 0;
        uint64_t dest = b->cfg.host64 ? b->cfg.host64 : 0xFFFFu; /* broadcast when no host is set */
        if (b->cfg.link != BB_TRANSPARENT) {
            data[n++] = b->cfg.family == BB_802154 ? TX64 : TRANSMIT_REQUEST;
            data[n++] = 0; /* frame id 0: no transmit status wanted */
            put32(data + n, (uint32_t)(dest >> 32));
            put32(data + n + 4, (uint32_t)dest);
            n += 8;
            if (b->cfg.family != BB_802154) { data[n++] = 0xFF; data[n++] = 0xFE; data[n++] = 0; } /* dest16, radius */
            data[n++] = 0; /* options */
        }
        n += telemetry_payload(b, now_ms, data + n);
        frame_out(b, data, n);
        b->telemetry_due = false;
        b->any_telemetry = true;
        b->last_telemetry_ms = now_ms;
        b->stats.telemetry_sent++;
    }
    if (b->out_len == 0 || cap < b->out_len) return 0;
    size_t n = b->out_len;
    memcpy(dst, b->out, n);
    b->out_len = 0;
    return n;
}
