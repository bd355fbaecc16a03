// Protocol frames: type, seq, payload, CRC-16/CCITT-FALSE; COBS-encoded, 0x00-terminated (as host/framing.py).
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "generated/protocol.h"

namespace tc {

inline constexpr size_t kFrameMax = 2 + msg::kMaxPayload + 2;         // decoded: type, seq, payload, CRC
inline constexpr size_t kEncodedMax = kFrameMax + kFrameMax / 254 + 2;  // COBS overhead and the delimiter

uint16_t crc16(const uint8_t* data, size_t len);

// Encodes one frame into out (kEncodedMax bytes), delimiter included; returns its length.
size_t encode_frame(uint8_t type, uint8_t seq, const uint8_t* payload, size_t len, uint8_t* out);

// Byte-at-a-time decoder for the receive path: never blocks, never allocates, counts bad frames.
class Deframer {
public:
    // true when byte completed a valid frame, then type()/seq()/payload()/payload_len() describe it
    bool push(uint8_t byte);
    uint8_t type() const { return frame_[0]; }
    uint8_t seq() const { return frame_[1]; }
    const uint8_t* payload() const { return frame_ + 2; }
    size_t payload_len() const { return frame_len_ - 4; }
    uint32_t bad_frames() const { return bad_; }

private:
    bool finish();
    uint8_t buf_[kEncodedMax];
    size_t n_ = 0;
    bool overflow_ = false;
    uint8_t frame_[kFrameMax];
    size_t frame_len_ = 0;
    uint32_t bad_ = 0;
};

}  // namespace tc
