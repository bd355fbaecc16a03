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
// projection of three int32 fits in 34 bits and seven such distances in 38
inline int64_t region_violation(const Region& r, const int32_t q_nm[kInputs]) {
    int64_t v = 0;
    // unrolled, so the directions (0 or +-1) fold into adds and subtracts
#pragma GCC unroll 8
    for (int f = 0; f < kRegionFaces; ++f) {
        int64_t d = 0;
#pragma GCC unroll 4
        for (int k = 0; k < kInputs; ++k) d += int64_t(kRegionDirections[f][k]) * q_nm[k];
        v += face_excess(d, r.lo_nm[f], r.hi_nm[f]);
    }
    return v;
}

}  // namespace tc
