// COBS framing and CRC-16 of the serial protocol.
#include "framing.h"

namespace tc {

namespace {
// CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF), a byte at a time from a table built at compile time from the
// polynomial: 8x fewer steps than bit by bit, which mattered at 1 kHz telemetry (~5 000 instructions a frame)
struct Crc16Table {
    uint16_t v[256];
    constexpr Crc16Table() : v() {
        for (int n = 0; n < 256; ++n) {
            uint16_t crc = uint16_t(n << 8);
            for (int b = 0; b < 8; ++b) crc = (crc & 0x8000) ? uint16_t((crc << 1) ^ 0x1021) : uint16_t(crc << 1);
            v[n] = crc;
        }
    }
};
constexpr Crc16Table kCrc16;
}  // namespace

uint16_t crc16(const uint8_t* data, size_t len) {
    uint16_t crc = 0xFFFF;
    for (size_t i = 0; i < len; ++i) crc = uint16_t((crc << 8) ^ kCrc16.v[(crc >> 8) ^ data[i]]);
    return crc;
}

size_t encode_frame(uint8_t type, uint8_t seq, const uint8_t* payload, size_t len, uint8_t* out) {
    uint8_t raw[kFrameMax];
    if (len > msg::kMaxPayload) return 0;
    raw[0] = type;
    raw[1] = seq;
    for (size_t k = 0; k < len; ++k) raw[2 + k] = payload[k];
    const uint16_t crc = crc16(raw, len + 2);
    raw[len + 2] = uint8_t(crc);
    raw[len + 3] = uint8_t(crc >> 8);
    const size_t n = len + 4;
    // COBS: each block starts with the distance to the next zero (or 0xFF for a full block of 254 non-zeros)
    size_t code_at = 0, o = 1;
    uint8_t code = 1;
    for (size_t i = 0; i < n; ++i) {
        if (raw[i] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
        } else {
            out[o++] = raw[i];
            if (++code == 0xFF) {
                out[code_at] = code;
                code_at = o++;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    out[o++] = 0;
    return o;
}

bool Deframer::push(uint8_t byte) {
    if (byte != 0) {
        if (n_ < sizeof(buf_))
            buf_[n_++] = byte;
        else
            overflow_ = true;
        return false;
    }
    const bool ok = n_ > 0 && !overflow_ && finish();
    if (!ok && (n_ > 0 || overflow_)) ++bad_;
    n_ = 0;
    overflow_ = false;
    return ok;
}

bool Deframer::finish() {
    size_t o = 0, i = 0;
    while (i < n_) {
        const uint8_t code = buf_[i++];
        if (code == 0) return false;
        for (int k = 1; k < code; ++k) {
            if (i >= n_ || o >= kFrameMax) return false;
            frame_[o++] = buf_[i++];
        }
        if (code != 0xFF && i < n_) {
            if (o >= kFrameMax) return false;
            frame_[o++] = 0;
        }
    }
    if (o < 4) return false;
    const uint16_t crc = uint16_t(frame_[o - 2] | (frame_[o - 1] << 8));
    if (crc16(frame_, o - 2) != crc) return false;
    frame_len_ = o;
    return true;
}

}  // namespace tc
