// Little-endian field writer and bounds-checked reader for protocol payloads (used by generated/protocol.h).
#pragma once

#include <stddef.h>
#include <stdint.h>

namespace tc {

class Writer {
public:
    explicit Writer(uint8_t* out) : out_(out) {}
    void put(uint8_t v) { out_[n_++] = v; }
    void put(uint16_t v) { put_le(v, 2); }
    void put(uint32_t v) { put_le(v, 4); }
    void put(int16_t v) { put_le(uint16_t(v), 2); }
    void put(int32_t v) { put_le(uint32_t(v), 4); }
    template <typename T>
    void put(const T* v, int count) {
        for (int k = 0; k < count; ++k) put(v[k]);
    }
    void put_bytes(const uint8_t* data, uint8_t len) {
        put(len);
        for (int k = 0; k < len; ++k) out_[n_++] = data[k];
    }
    size_t size() const { return n_; }

private:
    void put_le(uint32_t v, int bytes) {
        for (int k = 0; k < bytes; ++k) out_[n_++] = uint8_t(v >> (8 * k));
    }
    uint8_t* out_;
    size_t n_ = 0;
};

class Reader {
public:
    Reader(const uint8_t* in, size_t len) : in_(in), len_(len) {}
    void get(uint8_t* v) { *v = uint8_t(get_le(1)); }
    void get(uint16_t* v) { *v = uint16_t(get_le(2)); }
    void get(uint32_t* v) { *v = get_le(4); }
    void get(int16_t* v) { *v = int16_t(uint16_t(get_le(2))); }
    void get(int32_t* v) { *v = int32_t(get_le(4)); }
    template <typename T>
    void get(T* v, int count) {
        for (int k = 0; k < count; ++k) get(&v[k]);
    }
    void get_bytes(uint8_t* data, uint8_t* len, size_t max) {
        uint8_t n = 0;
        get(&n);
        if (!ok_ || n > max || pos_ + n > len_) {
            ok_ = false;
            *len = 0;
            return;
        }
        for (int k = 0; k < n; ++k) data[k] = in_[pos_++];
        *len = n;
    }
    bool ok() const { return ok_; }
    bool at_end() const { return pos_ == len_; }

private:
    uint32_t get_le(int bytes) {
        if (pos_ + size_t(bytes) > len_) {
            ok_ = false;
            return 0;
        }
        uint32_t v = 0;
        for (int k = 0; k < bytes; ++k) v |= uint32_t(in_[pos_++]) << (8 * k);
        return v;
    }
    const uint8_t* in_;
    size_t len_;
    size_t pos_ = 0;
    bool ok_ = true;
};

}  // namespace tc
