// Two-slot flash storage with sequence numbers and CRCs.
#include "storage.h"

#include "weights.h"

namespace tc {

static constexpr uint32_t kWeightMagic = 0x544C5357u;  // "WSLT"
static constexpr uint32_t kParamMagic = 0x4D524150u;   // "PARM"
static constexpr uint32_t kActivated = 0xA5A5A5A5u;

size_t Storage::weight_capacity() const {
    size_t bytes = 0;
    for (int s = 0; s < 2; ++s) {
        size_t slot = 0;
        for (size_t k = 0; k < layout_.weight_slot_sectors; ++k) slot += flash_.sector_size(layout_.weight_slot[s] + k);
        bytes = s == 0 || slot < bytes ? slot : bytes;
    }
    return bytes - kHeader;
}

size_t Storage::param_capacity() const {
    const size_t a = flash_.sector_size(layout_.param_slot[0]), b = flash_.sector_size(layout_.param_slot[1]);
    return (a < b ? a : b) - kHeader;
}

Storage::Header Storage::read_header(size_t addr) const {
    Header h;
    const uint8_t* p = flash_.read(addr);
    uint8_t* hp = reinterpret_cast<uint8_t*>(&h);
    for (size_t k = 0; k < sizeof(h); ++k) hp[k] = p[k];
    return h;
}

bool Storage::slot_valid(size_t addr, uint32_t magic, bool need_activated, size_t max_len, uint32_t* seq) const {
    const Header h = read_header(addr);
    const uint8_t* p = flash_.read(addr);
    if (h.magic != magic || h.length == 0 || h.length > max_len) return false;
    if (need_activated && h.activated != kActivated) return false;
    if (crc32(p + kHeader, h.length) != h.crc32) return false;
    *seq = h.sequence;
    return true;
}

int Storage::newest(bool weights) const {
    int best = -1;
    uint32_t best_seq = 0;
    for (int s = 0; s < 2; ++s) {
        uint32_t seq;
        const bool ok = weights ? slot_valid(weight_addr(s), kWeightMagic, true,
                                             weight_capacity(), &seq)
                                : slot_valid(param_addr(s), kParamMagic, false, param_capacity(), &seq);
        if (ok && (best < 0 || int32_t(seq - best_seq) > 0)) {  // wrap-safe comparison
            best = s;
            best_seq = seq;
        }
    }
    return best;
}

const uint8_t* Storage::active_weights(size_t* len, int* slot) const {
    const int s = newest(true);
    if (slot) *slot = s;
    if (s < 0) return nullptr;
    *len = read_header(weight_addr(s)).length;
    return flash_.read(weight_addr(s)) + kHeader;
}

const uint8_t* Storage::slot_weights(int slot, size_t* len) const {
    uint32_t seq;
    if (slot < 0 || slot > 1 || !slot_valid(weight_addr(slot), kWeightMagic, true, weight_capacity(), &seq))
        return nullptr;
    *len = read_header(weight_addr(slot)).length;
    return flash_.read(weight_addr(slot)) + kHeader;
}

Storage::SlotContent Storage::inspect_weight_slot(int slot) const {
    const size_t addr = weight_addr(slot);
    const uint8_t* p = flash_.read(addr);
    bool blank_header = true;
    for (size_t k = 0; k < kHeader; ++k) blank_header = blank_header && p[k] == 0xFF;
    if (blank_header) {  // an erased slot, or chunks written before the power failed (the header comes last)
        const uint32_t* data = reinterpret_cast<const uint32_t*>(p + kHeader);  // sector-aligned: word reads
        for (size_t k = 0; k < weight_capacity() / 4; ++k)
            if (data[k] != 0xFFFFFFFFu) return SlotContent::data_without_header;
        return SlotContent::erased;
    }
    uint32_t seq;
    if (!slot_valid(addr, kWeightMagic, false, weight_capacity(), &seq)) return SlotContent::damaged;
    return read_header(addr).activated == kActivated ? SlotContent::activated : SlotContent::unactivated;
}

bool Storage::begin_weights(uint32_t size) {
    committed_ = false;
    upload_slot_ = -1;
    if (size == 0 || size > weight_capacity()) return false;
    const int active = newest(true);
    const int target = active == 0 ? 1 : 0;
    for (size_t k = 0; k < layout_.weight_slot_sectors; ++k)
        if (!flash_.erase(layout_.weight_slot[target] + k)) return false;
    upload_slot_ = target;
    upload_size_ = size;
    upload_written_ = 0;
    return true;
}

bool Storage::write_weights(uint32_t offset, const uint8_t* data, size_t len) {
    if (upload_slot_ < 0 || committed_ || offset != upload_written_ || offset + len > upload_size_) return false;
    if (!flash_.program(weight_addr(upload_slot_) + kHeader + offset, data, len)) return false;
    upload_written_ += uint32_t(len);
    return true;
}

const uint8_t* Storage::pending_weights() const {
    return upload_slot_ < 0 ? nullptr : flash_.read(weight_addr(upload_slot_) + kHeader);
}

bool Storage::commit_weights(uint32_t expected_crc) {
    if (upload_slot_ < 0 || committed_ || upload_written_ != upload_size_) return false;
    const uint8_t* data = pending_weights();
    if (crc32(data, upload_size_) != expected_crc) return false;
    int active;
    size_t len;
    const uint8_t* current = active_weights(&len, &active);
    uint32_t seq = 1;
    if (current) seq = read_header(weight_addr(active)).sequence + 1;
    Header h = {kWeightMagic, seq, upload_size_, expected_crc, 0xFFFFFFFFu, {}};
    for (uint32_t& r : h.reserved) r = 0xFFFFFFFFu;
    if (!flash_.program(weight_addr(upload_slot_), reinterpret_cast<const uint8_t*>(&h), sizeof(h))) return false;
    uint32_t check;
    if (!slot_valid(weight_addr(upload_slot_), kWeightMagic, false, upload_size_, &check)) return false;
    committed_ = true;
    return true;
}

bool Storage::activate_weights() {
    if (upload_slot_ < 0 || !committed_) return false;
    const uint32_t word = kActivated;
    if (!flash_.program(weight_addr(upload_slot_) + 16, reinterpret_cast<const uint8_t*>(&word), 4)) return false;
    int slot;
    size_t len;
    const bool ok = active_weights(&len, &slot) != nullptr && slot == upload_slot_;
    upload_slot_ = -1;
    committed_ = false;
    return ok;
}

bool Storage::load_params(uint8_t* out, size_t len) const {
    const int s = newest(false);
    if (s < 0) return false;
    if (read_header(param_addr(s)).length != len) return false;
    const uint8_t* p = flash_.read(param_addr(s));
    for (size_t k = 0; k < len; ++k) out[k] = p[kHeader + k];
    return true;
}

size_t Storage::params_length() const {
    const int s = newest(false);
    return s < 0 ? 0 : read_header(param_addr(s)).length;
}

bool Storage::save_params(const uint8_t* data, size_t len) {
    if (len == 0 || len > param_capacity()) return false;
    const int s = newest(false);
    uint32_t seq = 1;
    if (s >= 0) seq = read_header(param_addr(s)).sequence + 1;
    const int target = s == 0 ? 1 : 0;
    if (!flash_.erase(layout_.param_slot[target])) return false;
    if (!flash_.program(param_addr(target) + kHeader, data, len)) return false;
    Header h = {kParamMagic, seq, uint32_t(len), crc32(data, len), 0xFFFFFFFFu, {}};
    for (uint32_t& r : h.reserved) r = 0xFFFFFFFFu;
    if (!flash_.program(param_addr(target), reinterpret_cast<const uint8_t*>(&h), sizeof(h))) return false;
    uint32_t check;
    return slot_valid(param_addr(target), kParamMagic, false, len, &check);
}

}  // namespace tc
