// The region of cable space a model's training data covered (host/region.py), and how far a pose lies outside it.
#pragma once

#include <stdint.h>

#include "generated/formats.h"

namespace tc {

// lower and upper bounds of the faces' projections, nm; INT32_MIN / INT32_MAX for a model that carried no region
struct Region {
    int32_t lo_nm[kRegionFaces];
    int32_t hi_nm[kRegionFaces];
};

// how far one face's projection d lies outside [lo, hi] (lo <= hi, so at most one side)
inline int64_t face_excess(int64_t d, int32_t lo, int32_t hi) { return d < lo ? lo - d : d > hi ? d - hi : 0; }

// sum over faces of max(0, lo - d.q, d.q - hi), as host.fixedpoint.region_violation: exact in int64, since a
// projection of six int32 fits in 35 bits and thirteen such distances in 39
inline int64_t region_violation(const Region& r, const int32_t q_nm[kInputs]) {
    int64_t v = 0;
    // unrolled, so the directions (0 or +-1) fold into adds and subtracts
#pragma GCC unroll 16
    for (int f = 0; f < kRegionFaces; ++f) {
        int64_t d = 0;
#pragma GCC unroll 8
        for (int k = 0; k < kInputs; ++k) d += int64_t(kRegionDirections[f][k]) * q_nm[k];
        v += face_excess(d, r.lo_nm[f], r.hi_nm[f]);
    }
    return v;
}

// each face's projection d.q of a pose (exact in int64, as region_violation)
inline void region_project(const int32_t q_nm[kInputs], int64_t proj[kRegionFaces]) {
#pragma GCC unroll 16
    for (int f = 0; f < kRegionFaces; ++f) {
        int64_t d = 0;
#pragma GCC unroll 8
        for (int k = 0; k < kInputs; ++k) d += int64_t(kRegionDirections[f][k]) * q_nm[k];
        proj[f] = d;
    }
}

// How region_violation changes when cable k moves by delta from the pose of `proj`, and with `apply`, `proj` then
// holds the moved pose's projections. Only the faces that hold cable k change (four of 2n + 1: its own, its two
// pairs and the common take-up), so a guard that tries one cable at a time costs O(n), not O(n^2) (with k a
// compile-time index the zero directions fold away).
inline int64_t region_move_change(const Region& r, int64_t proj[kRegionFaces], int k, int64_t delta, bool apply) {
    int64_t change = 0;
#pragma GCC unroll 16
    for (int f = 0; f < kRegionFaces; ++f) {
        const int d = kRegionDirections[f][k];
        if (d == 0) continue;
        const int64_t moved = proj[f] + d * delta;
        if (apply) {
            proj[f] = moved;
        } else {
            change += face_excess(moved, r.lo_nm[f], r.hi_nm[f]) - face_excess(proj[f], r.lo_nm[f], r.hi_nm[f]);
        }
    }
    return change;
}

}  // namespace tc
