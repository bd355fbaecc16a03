// Validating a weight blob (format in host/weights_blob.py) before the model reads it in place.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "generated/blob_layout.h"
#include "generated/formats.h"
#include "region.h"

namespace tc {

enum class BlobStatus : uint8_t {
    ok = 0,
    too_short,
    bad_magic,
    bad_version,
    bad_header,
    unsupported_shape,
    format_mismatch,
    bad_formats,
    bad_rate,
    bad_region,
    bad_length,
    bad_crc,
    bad_deadband,
    misaligned,
    wrong_cables,  // a blob for another cable count than the build's
};

const char* blob_status_text(BlobStatus status);

struct BlobInfo {
    int hidden = 0;
    int cell_frac = 0;
    int head_frac = 0;
    uint8_t model_id[16] = {};
    int32_t lambda_mN[kInputs] = {};
    uint32_t model_rate_hz = 0;  // the rate of the training data: the LSTM steps at this rate
    Region region = {};          // where the training data went: the controller does not command poses outside
    int32_t band_lo_mN[kInputs] = {};  // the measured tension band of the training data per cable (band guard)
    int32_t band_hi_mN[kInputs] = {};
    uint32_t crc32 = 0;
    uint32_t stored_crc32 = 0;  // what the blob claims, for the error message
    size_t size = 0;
};

// CRC-32 (IEEE, as zlib.crc32), bitwise: it runs once per load, so no 1 KB table in flash
uint32_t crc32(const uint8_t* data, size_t len, uint32_t crc = 0);

// Same checks in the same order as host.weights_blob.check; fills info when ok
BlobStatus check_blob(const uint8_t* blob, size_t len, BlobInfo* info);

inline uint16_t read_u16(const uint8_t* p) { return uint16_t(p[0] | (p[1] << 8)); }
inline uint32_t read_u32(const uint8_t* p) {
    return uint32_t(p[0]) | (uint32_t(p[1]) << 8) | (uint32_t(p[2]) << 16) | (uint32_t(p[3]) << 24);
}

}  // namespace tc
