/* The blimp board's portable core (board.h, PROTOCOL.md). */
#include "board.h"

#include <string.h>

enum {
    START = 0x7E, ESCAPE = 0x7D, XON = 0x11, XOFF = 0x13,
    RX64 = 0x80, RX16 = 0x81, RECEIVE_PACKET = 0x90,
    TX64 = 0x00, TRANSMIT_REQUEST = 0x10,
    AT_RESPONSE = 0x88, TX_STATUS_802154 = 0x89, MODEM_STATUS = 0x8A, TRANSMIT_STATUS = 0x8B,
    MAGIC = 0x42, PAYLOAD_VERSION = 1, TELEMETRY_MAGIC = 0x54, TELEMETRY_VERSION = 4,
};

static uint32_t be32(const uint8_t *p) {
    return ((uint32_t)p[0] << 24) | ((uint32_t)p[1] << 16) | ((uint32_t)p[2] << 8) | p[3];
}

static uint64_t be64(const uint8_t *p) { return ((uint64_t)be32(p) << 32) | be32(p + 4); }

static void put32(uint8_t *p, uint32_t v) {
    p[0] = (uint8_t)(v >> 24); p[1] = (uint8_t)(v >> 16); p[2] = (uint8_t)(v >> 8); p[3] = (uint8_t)v;
}

static uint64_t le64(const uint8_t *p) {
    uint64_t v = 0;
    for (int i = 7; i >= 0; i--) v = (v << 8) | p[i];
    return v;
}

static void put64(uint8_t *p, uint64_t v) { put32(p, (uint32_t)(v >> 32)); put32(p + 4, (uint32_t)v); }

#define ROTL(x, b) (uint64_t)(((x) << (b)) | ((x) >> (64 - (b))))
#define SIPROUND                                                                                     \
    do {                                                                                             \
        v0 += v1; v1 = ROTL(v1, 13); v1 ^= v0; v0 = ROTL(v0, 32);                                    \
        v2 += v3; v3 = ROTL(v3, 16); v3 ^= v2;                                                       \
        v0 += v3; v3 = ROTL(v3, 21); v3 ^= v0;                                                       \
        v2 += v1; v1 = ROTL(v1, 17); v1 ^= v2; v2 = ROTL(v2, 32);                                    \
    } while (0)

/* SipHash-2-4 (Aumasson and Bernstein, 2012), the reference algorithm: a keyed 64-bit MAC, fast on
   8-bit machines (no tables, additions, rotations and XORs only). */
uint64_t bb_siphash24(const uint8_t key[BB_KEY_LEN], const uint8_t *data, size_t n) {
    uint64_t k0 = le64(key), k1 = le64(key + 8);
    uint64_t v0 = 0x736f6d6570736575ULL ^ k0, v1 = 0x646f72616e646f6dULL ^ k1;
    uint64_t v2 = 0x6c7967656e657261ULL ^ k0, v3 = 0x7465646279746573ULL ^ k1;
    size_t whole = n - n % 8;
    for (size_t i = 0; i < whole; i += 8) {
        uint64_t m = le64(data + i);
        v3 ^= m;
        SIPROUND; SIPROUND;
        v0 ^= m;
    }
    uint64_t last = (uint64_t)n << 56;
    for (size_t i = 0; i < n % 8; i++) last |= (uint64_t)data[whole + i] << (8 * i);
    v3 ^= last;
    SIPROUND; SIPROUND;
    v0 ^= last;
    v2 ^= 0xff;
    SIPROUND; SIPROUND; SIPROUND; SIPROUND;
    return v0 ^ v1 ^ v2 ^ v3;
}

/* The MAC bytes (SipHash's output, little-endian) of data followed by an 8-byte context (big-endian). */
static bool mac_ok(const bb_board *b, const uint8_t *data, size_t n, const uint8_t *mac, const uint64_t *context) {
    uint8_t buf[BB_AUTH_PAYLOAD_LEN + 8];
    memcpy(buf, data, n);
    if (context) put64(buf + n, *context);
    uint64_t want = bb_siphash24(b->cfg.key, buf, n + (context ? 8u : 0u));
    uint8_t diff = 0;
    for (int i = 0; i < 8; i++) diff |= (uint8_t)(mac[i] ^ (uint8_t)(want >> (8 * i))); /* constant time */
    return diff == 0;
}

static void put_mac(const bb_board *b, uint8_t *data, size_t n) {
    uint64_t mac = bb_siphash24(b->cfg.key, data, n);
    for (int i = 0; i < 8; i++) data[n + (size_t)i] = (uint8_t)(mac >> (8 * i));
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

size_t bb_config_size(void) { return sizeof(bb_config); }
size_t bb_stats_size(void) { return sizeof(bb_stats); }
size_t bb_command_size(void) { return sizeof(bb_command); }
size_t bb_drive_size(void) { return sizeof(bb_drive); }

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

static void queue_rf(bb_board *b, const uint8_t *rf, size_t n);

uint32_t bb_session_tag(const bb_board *b) { return b->have_session ? (uint32_t)b->session : 0u; }

static uint64_t keyed(const bb_board *b, const char tag[4], uint64_t x, uint64_t y) {
    uint8_t seed[20];
    memcpy(seed, tag, 4);
    put64(seed + 4, x);
    put64(seed + 12, y);
    return bb_siphash24(b->cfg.key, seed, sizeof seed);
}

/* The challenge the next HELLO must answer: unguessable without the key, never the same twice (the
   boot id and a count go into it). */
static uint64_t current_challenge(bb_board *b) {
    if (!b->have_challenge) {
        b->challenge = keyed(b, "chal", b->cfg.boot_id, b->challenges_made++);
        b->have_challenge = true;
    }
    return b->challenge;
}

static void queue_challenge(bb_board *b) {
    uint8_t answer[BB_CHALLENGE_LEN];
    answer[0] = 0x43;
    answer[1] = 2;
    put64(answer + 2, current_challenge(b));
    put_mac(b, answer, 10);
    queue_rf(b, answer, sizeof answer);
}

/* PROBE: 'P' | 2, from anyone: answered by CHALLENGE: 'C' | 2 | challenge (8) | MAC. Asking again
   changes nothing. The answer never takes the place of a frame not yet sent (a SESSION confirmation
   that PROBEs right after a HELLO would otherwise erase): it waits, one at most, for bb_take_output. */
static bool take_probe(bb_board *b, const uint8_t *rf, size_t n) {
    if (n != BB_PROBE_LEN || rf[1] != 2) return reject(b, BB_REJECT_PAYLOAD);
    if (b->out_len == 0)
        queue_challenge(b);
    else
        b->challenge_due = true;
    return false;
}

/* HELLO: 'H' | 2 | the current challenge (8) | host nonce (8) | MAC. Only the key's holder can make one,
   and only once: the session is SipHash(key, challenge, nonce), its counters from 0, and the challenge
   changes, so a recorded HELLO is worth nothing. Confirmed by SESSION: 'S' | 2 | session (8) | nonce (8)
   | MAC. */
static bool take_hello(bb_board *b, const uint8_t *rf, size_t n) {
    if (n != BB_HELLO_LEN || rf[1] != 2) return reject(b, BB_REJECT_PAYLOAD);
    if (!mac_ok(b, rf, 18, rf + 18, NULL)) return reject(b, BB_REJECT_MAC);
    if (!b->have_challenge || be64(rf + 2) != b->challenge) return reject(b, BB_REJECT_REPLAY);
    b->session = keyed(b, "sess", b->challenge, be64(rf + 10));
    b->have_session = true;
    b->last_counter = 0;
    b->have_challenge = false; /* the next one is new */
    b->stats.sessions++;
    b->challenge_due = false; /* a challenge asked for before is stale: the HELLO used it */
    uint8_t answer[BB_SESSION_LEN];
    answer[0] = 0x53;
    answer[1] = 2;
    put64(answer + 2, b->session);
    memcpy(answer + 10, rf + 10, 8);
    put_mac(b, answer, 18);
    queue_rf(b, answer, sizeof answer);
    return false;
}

static bool take_command(bb_board *b, uint32_t now_ms, uint32_t seq, uint8_t flags, const uint8_t *motors);

/* An authenticated command: 'B' | 2 | session tag u32 | counter u32 | seq u32 | flags | M1..M4 | MAC over
   the 23 bytes before it and the whole 64-bit session. */
static bool take_auth_command(bb_board *b, uint32_t now_ms, const uint8_t *rf, size_t n) {
    if (n != BB_AUTH_PAYLOAD_LEN) return reject(b, BB_REJECT_PAYLOAD);
    uint32_t tag = be32(rf + 2), counter = be32(rf + 6);
    if (!b->have_session || (uint32_t)b->session != tag) return reject(b, BB_REJECT_SESSION);
    if (!mac_ok(b, rf, 23, rf + 23, &b->session)) return reject(b, BB_REJECT_MAC);
    if (rf[14] & (uint8_t)~(BB_FLAG_ARMED | BB_FLAG_ESTOP)) return reject(b, BB_REJECT_PAYLOAD);
    if (counter <= b->last_counter) return reject(b, BB_REJECT_REPLAY);
    b->last_counter = counter;
    return take_command(b, now_ms, be32(rf + 10), rf[14], rf + 15);
}

/* The command payload, version 1: 'B' | 1 | seq u32 | flags | M1..M4 int16 | CRC-16 (big-endian). */
static bool take_payload(bb_board *b, uint32_t now_ms, const uint8_t *rf, size_t n) {
    if (n >= 2 && rf[0] == 0x50) return b->cfg.auth ? take_probe(b, rf, n) : reject(b, BB_REJECT_PAYLOAD);
    if (n >= 2 && rf[0] == 0x48) return b->cfg.auth ? take_hello(b, rf, n) : reject(b, BB_REJECT_PAYLOAD);
    if (n >= 2 && rf[0] == MAGIC && rf[1] == 2)
        return b->cfg.auth ? take_auth_command(b, now_ms, rf, n) : reject(b, BB_REJECT_PAYLOAD);
    if (n != BB_PAYLOAD_LEN) return reject(b, BB_REJECT_PAYLOAD);
    if (bb_crc16(rf, n - 2) != (uint16_t)((rf[n - 2] << 8) | rf[n - 1])) return reject(b, BB_REJECT_PAYLOAD);
    if (rf[0] != MAGIC || rf[1] != PAYLOAD_VERSION) return reject(b, BB_REJECT_PAYLOAD);
    if (b->cfg.auth) return reject(b, BB_REJECT_UNAUTHENTICATED); /* a keyed board takes no open command */
    uint8_t flags = rf[6];
    if (flags & (uint8_t)~(BB_FLAG_ARMED | BB_FLAG_ESTOP)) return reject(b, BB_REJECT_PAYLOAD);
    uint32_t seq = be32(rf + 2);
    if (b->have_seq && seq <= b->last_seq && (flags & BB_FLAG_ARMED) && !(flags & BB_FLAG_ESTOP)) {
        /* an old command must not drive the motors, but a disarm or estop may always stop them
           (the host's failsafe repeats its last seq) */
        return reject(b, BB_REJECT_STALE);
    }
    return take_command(b, now_ms, seq, flags, rf + 7);
}

static bool take_command(bb_board *b, uint32_t now_ms, uint32_t seq, uint8_t flags, const uint8_t *motors) {
    if (!b->have_seq || seq > b->last_seq) {
        b->last_seq = seq;
        b->have_seq = true;
    }
    b->command.seq = seq;
    b->command.flags = flags;
    for (int i = 0; i < 4; i++)
        b->command.motors[i] = (int16_t)(uint16_t)((motors[2 * i] << 8) | motors[2 * i + 1]);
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

/* The telemetry payload (PROTOCOL.md 4): 'T' | version 4 | board ms u32 | last seq u32 | accepted u32 |
   rejected u16 (saturating) | status (bit 0 link up, 1 armed, 2 estop, 3 a range reading) | sections |
   the sections the byte names, in its bit order (range: the command's age ms u16, reading seq u32, its ms
   u32, its pulse width us u16; battery: mV u16) | CRC-16 | a MAC of the session when its bit is set (a
   board with a key, in a session). A new field is a new section: its bit and its bytes, no new version. */
static size_t telemetry_payload(const bb_board *b, uint32_t now_ms, uint8_t *p) {
    uint32_t rejected = 0;
    for (int i = 0; i < BB_REJECT_REASONS; i++) rejected += b->stats.rejected[i];
    bool range = b->cfg.ultrasonic;
    bool mac = b->cfg.auth && b->have_session;
    p[0] = TELEMETRY_MAGIC;
    p[1] = TELEMETRY_VERSION;
    put32(p + 2, now_ms);
    put32(p + 6, b->last_seq);
    put32(p + 10, b->stats.accepted);
    p[14] = (uint8_t)((rejected > 0xFFFFu ? 0xFFFFu : rejected) >> 8);
    p[15] = (uint8_t)(rejected > 0xFFFFu ? 0xFFu : rejected);
    p[16] = (uint8_t)((bb_link_up(b, now_ms) ? 1u : 0u) | ((b->command.flags & BB_FLAG_ARMED) ? 2u : 0u) |
                      ((b->command.flags & BB_FLAG_ESTOP) ? 4u : 0u) | (range && b->have_reading ? 8u : 0u));
    p[17] = (uint8_t)((range ? BB_SECTION_RANGE : 0u) | (b->have_battery ? BB_SECTION_BATTERY : 0u) |
                      (mac ? BB_SECTION_MAC : 0u));
    size_t n = BB_TELEMETRY_LEN - 2u;
    if (range) {
        /* how long ago the newest command was taken: the host's round trip without the board's wait */
        uint32_t age = b->have_valid ? (uint32_t)(now_ms - b->last_valid_ms) : 0xFFFFu;
        p[n] = (uint8_t)((age > 0xFFFFu ? 0xFFFFu : age) >> 8);
        p[n + 1] = (uint8_t)(age > 0xFFFFu ? 0xFFu : age);
        put32(p + n + 2, b->reading_seq);
        put32(p + n + 6, b->reading_ms);
        p[n + 10] = (uint8_t)(b->reading_width_us >> 8);
        p[n + 11] = (uint8_t)b->reading_width_us;
        n += BB_RANGE_SECTION_LEN;
    }
    if (b->have_battery) {
        p[n] = (uint8_t)(b->battery_mv >> 8);
        p[n + 1] = (uint8_t)b->battery_mv;
        n += BB_BATTERY_SECTION_LEN;
    }
    uint16_t crc = bb_crc16(p, n);
    p[n] = (uint8_t)(crc >> 8);
    p[n + 1] = (uint8_t)crc;
    n += 2;
    if (mac) { /* SipHash over the report and the whole session, as a command's: only the board makes it */
        uint8_t buf[BB_TELEMETRY_MAX];
        memcpy(buf, p, n);
        put64(buf + n, b->session);
        uint64_t tag = bb_siphash24(b->cfg.key, buf, n + 8u);
        for (int i = 0; i < 8; i++) p[n + (size_t)i] = (uint8_t)(tag >> (8 * i));
        n += BB_MAC_LEN;
    }
    return n;
}

void bb_battery_reading(bb_board *b, uint16_t millivolts) {
    b->have_battery = true;
    b->battery_mv = millivolts;
}

void bb_range_reading(bb_board *b, uint32_t sample_ms, uint16_t width_us) {
    b->reading_seq = b->have_reading ? b->reading_seq + 1u : 0u;
    b->have_reading = true;
    b->reading_ms = sample_ms;
    b->reading_width_us = width_us;
    b->reading_due = b->cfg.telemetry && b->cfg.ultrasonic;
    b->stats.readings++;
    if (width_us == 0) b->stats.readings_lost++;
}

uint16_t bb_pulse_width_us(uint32_t rise_ms, uint16_t rise_tick, uint32_t fall_ms, uint16_t fall_tick,
                           uint16_t ticks_per_ms) {
    uint32_t whole = fall_ms - rise_ms;
    if (whole > 0xFFFFu / (ticks_per_ms ? ticks_per_ms : 1u) + 1u) return 0xFFFFu; /* longer than any pulse */
    int32_t us = (int32_t)(whole * ticks_per_ms) + (int32_t)fall_tick - (int32_t)rise_tick;
    if (us < 0) return 0; /* captures out of order: no pulse */
    return (uint16_t)(us > 0xFFFF ? 0xFFFF : us);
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

/* RF data for the host, in the family's transmit request (or the transparent envelope), queued. */
static void queue_rf(bb_board *b, const uint8_t *rf, size_t n) {
    uint8_t data[BB_OUTPUT_CAP - 4];
    size_t len = 0;
    uint64_t dest = b->cfg.host64 ? b->cfg.host64 : 0xFFFFu; /* broadcast when no host is set */
    if (b->cfg.link != BB_TRANSPARENT) {
        data[len++] = b->cfg.family == BB_802154 ? TX64 : TRANSMIT_REQUEST;
        data[len++] = 0; /* frame id 0: no transmit status wanted */
        put64(data + len, dest);
        len += 8;
        if (b->cfg.family != BB_802154) { data[len++] = 0xFF; data[len++] = 0xFE; data[len++] = 0; } /* dest16, radius */
        data[len++] = 0; /* options */
    }
    memcpy(data + len, rf, n);
    frame_out(b, data, len + n);
}

size_t bb_take_output(bb_board *b, uint32_t now_ms, uint8_t *dst, size_t cap) {
    if (b->out_len == 0 && b->challenge_due) { /* a PROBE's answer that waited for the frame before it */
        b->challenge_due = false;
        queue_challenge(b);
    }
    /* a new range reading goes out at once (the host flies on it); command reports at most once a period */
    if (b->out_len == 0 && (b->reading_due || (b->telemetry_due &&
        (!b->any_telemetry || b->cfg.telemetry_period_ms == 0 ||
         (uint32_t)(now_ms - b->last_telemetry_ms) >= b->cfg.telemetry_period_ms)))) {
        uint8_t rf[BB_TELEMETRY_MAX];
        queue_rf(b, rf, telemetry_payload(b, now_ms, rf));
        b->telemetry_due = b->reading_due = false;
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
