// Weight blob validation and CRC-32.
#include "weights.h"

#include "generated/blob_layout.h"
#include "generated/limits.h"

namespace tc {

const char* blob_status_text(BlobStatus status) {
    switch (status) {
        case BlobStatus::ok: return "ok";
        case BlobStatus::too_short: return "weight blob too short";
        case BlobStatus::bad_magic: return "not a weight blob (bad magic)";
        case BlobStatus::bad_version: return "weight blob of another format version; re-export it with host export-weights";
        case BlobStatus::bad_header: return "weight blob header size unexpected";
        case BlobStatus::unsupported_shape: return "unsupported model shape (supported: LSTM-32/64, FC-32, an output per input)";
        case BlobStatus::format_mismatch: return "weight blob made for other activation tables or number formats";
        case BlobStatus::bad_formats: return "weight blob has invalid cell or head formats";
        case BlobStatus::bad_rate: return "weight blob has an invalid model rate";
        case BlobStatus::bad_region: return "weight blob has a malformed region (a face's lower bound above its upper)";
        case BlobStatus::bad_length: return "weight blob length does not match its model shape";
        case BlobStatus::bad_crc: return "weight blob CRC mismatch";
        case BlobStatus::bad_deadband: return "weight blob has a malformed deadband or tension band";
        case BlobStatus::misaligned: return "weight blob not 8-byte aligned in memory";
        case BlobStatus::wrong_cables: return "weight blob for another cable count than this build's";
    }
    return "unknown weight blob error";
}

uint32_t crc32(const uint8_t* data, size_t len, uint32_t crc) {
    crc = ~crc;
    for (size_t i = 0; i < len; ++i) {
        crc ^= data[i];
        for (int b = 0; b < 8; ++b) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
    }
    return ~crc;
}

// the deadband head's formats and bounds, and the tension band, as host.fixedpoint.blob.check: after the CRC, since
// they sit in the payload
template <int H>
static bool deadband_ok(const uint8_t* blob, BlobInfo* info) {
    using L = BlobLayout<H>;
    for (int k = 0; k < kOutputs; ++k) {
        const int32_t floor = int32_t(read_u32(blob + L::lam_floor_mN + 4 * k));
        const int32_t ceil = int32_t(read_u32(blob + L::lam_ceil_mN + 4 * k));
        const int32_t lo = int32_t(read_u32(blob + L::band_lo_mN + 4 * k));
        const int32_t hi = int32_t(read_u32(blob + L::band_hi_mN + 4 * k));
        const int shift = blob[L::lam_shift + k];
        if (floor < 0 || floor > ceil || lo > hi || shift < 1 || shift > 62) return false;
        if (info) {
            info->band_lo_mN[k] = lo;
            info->band_hi_mN[k] = hi;
        }
    }
    return true;
}

BlobStatus check_blob(const uint8_t* blob, size_t len, BlobInfo* info) {
    // the common prefix (magic to outputs) first: every count's header starts with it
    if (len < kHeader_outputs + 2 + 4) return BlobStatus::too_short;
    for (int k = 0; k < 4; ++k)
        if (blob[kHeader_magic + k] != uint8_t(kBlobMagic[k])) return BlobStatus::bad_magic;
    if (read_u16(blob + kHeader_format_version) != kBlobFormatVersion) return BlobStatus::bad_version;
    if (read_u16(blob + kHeader_inputs) != kInputs) return BlobStatus::wrong_cables;  // it sizes the rest
    if (len < kBlobHeaderBytes + 4) return BlobStatus::too_short;
    if (read_u16(blob + kHeader_header_bytes) != kBlobHeaderBytes) return BlobStatus::bad_header;
    const int hidden = read_u16(blob + kHeader_hidden);
    if (blob_total_bytes(hidden) == 0 || read_u16(blob + kHeader_inputs) != kInputs || read_u16(blob + kHeader_head) != kHead ||
        read_u16(blob + kHeader_outputs) != kOutputs)
        return BlobStatus::unsupported_shape;
    if (blob[kHeader_lut_bits] != kLutBits || blob[kHeader_sigmoid_range_log2] != kSigmoidRangeLog2 ||
        blob[kHeader_tanh_range_log2] != kTanhRangeLog2 || blob[kHeader_z_frac] != kZFrac ||
        blob[kHeader_x_frac] != kXFrac)
        return BlobStatus::format_mismatch;
    const int cell_frac = blob[kHeader_cell_frac];
    const int head_frac = blob[kHeader_head_frac];
    if (cell_frac < kCellFracMin || cell_frac > kCellFracMax || head_frac > kQ15) return BlobStatus::bad_formats;
    const uint32_t model_rate = read_u32(blob + kHeader_model_rate_hz);
    if (model_rate < 1 || model_rate > uint32_t(limits::kSampleRateHz)) return BlobStatus::bad_rate;
    Region region;
    for (int f = 0; f < kRegionFaces; ++f) {
        region.lo_nm[f] = int32_t(read_u32(blob + kHeader_region_lo_nm + 4 * f));
        region.hi_nm[f] = int32_t(read_u32(blob + kHeader_region_hi_nm + 4 * f));
        if (region.lo_nm[f] > region.hi_nm[f]) return BlobStatus::bad_region;
    }
    if (read_u32(blob + kHeader_payload_bytes) + kBlobHeaderBytes + 4 != blob_total_bytes(hidden) ||
        len != blob_total_bytes(hidden))
        return BlobStatus::bad_length;
    const uint32_t stored = read_u32(blob + len - 4);
    const uint32_t actual = crc32(blob, len - 4);
    if (info) {
        info->stored_crc32 = stored;
        info->crc32 = actual;
    }
    if (stored != actual) return BlobStatus::bad_crc;
    static_assert(kSupportedHidden[0] == 32 && kSupportedHidden[1] == 64, "a deadband check per supported size");
    if (!(hidden == 32 ? deadband_ok<32>(blob, info) : deadband_ok<64>(blob, info)))
        return BlobStatus::bad_deadband;
    if (reinterpret_cast<uintptr_t>(blob) % 8 != 0) return BlobStatus::misaligned;
    if (info) {
        info->hidden = hidden;
        info->cell_frac = cell_frac;
        info->head_frac = head_frac;
        for (int k = 0; k < 16; ++k) info->model_id[k] = blob[kHeader_model_id + k];
        for (int k = 0; k < kInputs; ++k)
            info->lambda_mN[k] = int32_t(read_u32(blob + kHeader_lambda_mN + 4 * k));
        info->size = len;
        info->model_rate_hz = model_rate;
        info->region = region;
    }
    return BlobStatus::ok;
}

}  // namespace tc
