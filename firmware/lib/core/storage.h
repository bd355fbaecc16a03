// Flash storage of weights and parameters: two slots each, with a sequence number and a CRC, so the old copy
// stays valid until the new one is written and verified. The flash driver is an interface; SimFlash models
// NOR flash (erase a sector to 0xFF, programming only clears bits) for native builds and tests.
#pragma once

#include <stddef.h>
#include <stdint.h>

namespace tc {

class Flash {
public:
    // sectors may differ in size (STM32F4: 16, 64 and 128 KB); offsets are from the start of the mapped area
    virtual size_t sector_size(size_t sector) const = 0;
    virtual size_t sector_offset(size_t sector) const = 0;
    virtual size_t sector_count() const = 0;
    virtual bool erase(size_t sector) = 0;
    // programs len bytes at addr; fails if that would need a 0 bit to become 1 (not erased)
    virtual bool program(size_t addr, const uint8_t* data, size_t len) = 0;
    virtual const uint8_t* read(size_t addr) const = 0;  // memory-mapped
};

template <size_t SectorSize, size_t Sectors>
class SimFlash : public Flash {
public:
    static constexpr size_t kBytes = SectorSize * Sectors;  // the whole image, as a file keeps it
    SimFlash() {
        for (size_t k = 0; k < sizeof(mem_); ++k) mem_[k] = 0xFF;
    }
    size_t sector_size(size_t) const override { return SectorSize; }
    size_t sector_offset(size_t sector) const override { return sector * SectorSize; }
    size_t sector_count() const override { return Sectors; }
    bool erase(size_t sector) override {
        if (sector >= Sectors || writes_left_ == 0) return false;
        ++writes_;
        if (--writes_left_ == 0 && torn_) {  // power fails during the erase: half the sector is erased
            for (size_t k = 0; k < SectorSize / 2; ++k) mem_[sector * SectorSize + k] = 0xFF;
            return false;
        }
        for (size_t k = 0; k < SectorSize; ++k) mem_[sector * SectorSize + k] = 0xFF;
        return true;
    }
    bool program(size_t addr, const uint8_t* data, size_t len) override {
        if (addr + len > sizeof(mem_) || writes_left_ == 0) return false;
        ++writes_;
        const bool cut = --writes_left_ == 0 && torn_;  // power fails during it: only the first half lands
        const size_t n = cut ? len / 2 : len;
        for (size_t k = 0; k < n; ++k) {
            if ((mem_[addr + k] & data[k]) != data[k]) return false;
            mem_[addr + k] &= data[k];
        }
        return !cut;
    }
    const uint8_t* read(size_t addr) const override { return mem_ + addr; }
    uint8_t* raw() { return mem_; }
    // fault injection, a power cut: after n more erase/program calls every write fails; torn: the n-th call
    // itself is cut halfway (half a sector erased, half the bytes programmed)
    void cut_power_after(uint32_t n, bool torn = false) {
        writes_left_ = n;
        torn_ = torn;
    }
    void restore_power() { writes_left_ = 0xFFFFFFFFu; }
    uint32_t writes() const { return writes_; }  // erase and program calls so far

private:
    uint32_t writes_ = 0;
    alignas(8) uint8_t mem_[SectorSize * Sectors];
    uint32_t writes_left_ = 0xFFFFFFFFu;
    bool torn_ = false;
};

struct StorageLayout {
    size_t weight_slot[2];       // first sector of each weight slot
    size_t weight_slot_sectors;  // sectors per weight slot, contiguous
    size_t param_slot[2];        // one sector each
};

// A slot: a 64-byte header (magic, sequence, length, CRC32, activation word), then the data, 8-byte aligned.
class Storage {
public:
    static constexpr size_t kHeader = 64;

    Storage(Flash& flash, const StorageLayout& layout) : flash_(flash), layout_(layout) {}

    // the newest valid, activated weight blob (nullptr when none); slot gets its index
    const uint8_t* active_weights(size_t* len, int* slot) const;
    // the blob of weight slot `slot` when it is valid and activated, else nullptr
    const uint8_t* slot_weights(int slot, size_t* len) const;

    // what a weight slot holds, read from its header and data (a blank header costs a scan of the slot)
    enum class SlotContent { erased, activated, unactivated, data_without_header, damaged };
    SlotContent inspect_weight_slot(int slot) const;
    // weight upload into the slot that is not active: begin erases it, chunks program it in order,
    // commit verifies and writes the header, activate marks it the active one
    bool begin_weights(uint32_t size);
    bool write_weights(uint32_t offset, const uint8_t* data, size_t len);
    const uint8_t* pending_weights() const;  // the data written so far
    bool commit_weights(uint32_t crc32);
    bool activate_weights();
    int upload_slot() const { return upload_slot_; }  // the slot an upload in progress writes, else -1
    uint32_t upload_size() const { return upload_size_; }
    uint32_t upload_written() const { return upload_written_; }

    // parameters: a fixed-size record, newest valid copy wins
    bool load_params(uint8_t* out, size_t len) const;
    size_t params_length() const;  // the newest valid record's length, 0 when none (an older layout is shorter)
    bool save_params(const uint8_t* data, size_t len);

private:
    struct Header {
        uint32_t magic, sequence, length, crc32, activated, reserved[11];
    };
    static_assert(sizeof(Header) == kHeader, "slot header size");
    Header read_header(size_t addr) const;  // copied out: flash bytes carry no alignment promise for the struct
    size_t weight_addr(int slot) const { return flash_.sector_offset(layout_.weight_slot[slot]); }
    size_t param_addr(int slot) const { return flash_.sector_offset(layout_.param_slot[slot]); }
    size_t weight_capacity() const;  // data bytes a weight slot holds (its sectors are contiguous)
    size_t param_capacity() const;
    bool slot_valid(size_t addr, uint32_t magic, bool need_activated, size_t max_len, uint32_t* seq) const;
    int newest(bool weights) const;

    Flash& flash_;
    StorageLayout layout_;
    int upload_slot_ = -1;
    uint32_t upload_size_ = 0, upload_written_ = 0;
    bool committed_ = false;
};

}  // namespace tc
