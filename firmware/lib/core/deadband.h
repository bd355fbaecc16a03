// The paper's deadband law (eq. 8) on each cable, integrated to a command with rate and travel limits, and kept inside
// the model's training region.
#pragma once

#include <stdint.h>

#include "fixed.h"
#include "region.h"

namespace tc {

struct DeadbandParams {
    int32_t lambda_mN[kInputs];  // deadband half-width per cable, >= 0; 0: the model's deadband of the tick
    int32_t gain_q16;            // beta as nm per tick per mN, Q16
    int32_t max_step_nm;         // rate limit: largest move per tick
    int32_t q_min_nm;            // travel limits of the command
    int32_t q_max_nm;
};

// The measured tension band a model's training data kept, per cable (INT32_MIN / INT32_MAX: unbounded)
struct TensionBand {
    int32_t lo_mN[kInputs];
    int32_t hi_mN[kInputs];
};

// What a compliant tick's guards did (DeadbandController::step): bit 0, the region guard refused a move; bit 1, a cable's measured tension was
// outside the band (its moves further out were refused)
inline constexpr int32_t kGuardRegion = 1, kGuardBand = 2;

// Keeps a compliance offset on top of a setpoint: inside +-lambda it holds; outside it moves by
// -beta (F_ext - lambda sign F_ext) per tick, so a pull on a cable lets that cable out.
class DeadbandController {
public:
    void reset() {
        for (int k = 0; k < kInputs; ++k) offset_nm_[k] = 0;
    }

    // take_up (optional): cables found slack, which instead take up at the rate limit (a slack tendon can leave
    // its pulley, and the law alone leaves it slack wherever the model expects little tension).
    // command_nm holds the previous tick's command on entry and the next on return. The law's candidate moves
    // are then applied cable by cable (0, 1, 2, as host.fixedpoint.region_guard), each kept only if it does not
    // take the pose further outside the region: outward moves stop at a face, a pose outside can only come back.
    // lambda_mN: the deadband of this tick per cable. tension_mN and band: a cable measured above its band keeps only
    // moves that let it out, one below only moves that take it up (host.fixedpoint.band_guard), before the region.
    // Returns the guard bits (kGuardRegion, kGuardBand).
    int32_t step(const DeadbandParams& p, const Region& region, const TensionBand& band,
                 const int32_t lambda_mN[kInputs], const int32_t tension_mN[kInputs], const int32_t setpoint_nm[kInputs],
                 const int32_t f_ext_mN[kInputs], int32_t command_nm[kInputs], const bool* take_up = nullptr) {
        int32_t candidate[kInputs];
        int32_t flags = 0;
        for (int k = 0; k < kInputs; ++k) {
            const int64_t e = clamp64(f_ext_mN[k], -kExcessLimit_mN, kExcessLimit_mN);
            const int64_t lam = lambda_mN[k];
            const int64_t excess = e > lam ? e - lam : e < -lam ? e + lam : 0;
            const int64_t move = take_up && take_up[k] ? int64_t(p.max_step_nm)
                                 : clamp64(round_shift(-excess * p.gain_q16, kControlGainFrac),
                                           -int64_t(p.max_step_nm), p.max_step_nm);
            candidate[k] = int32_t(clamp64(int64_t(setpoint_nm[k]) + offset_nm_[k] + move, p.q_min_nm, p.q_max_nm));
            const bool above = tension_mN[k] > band.hi_mN[k], below = tension_mN[k] < band.lo_mN[k];
            if (above || below) flags |= kGuardBand;
            if ((above && candidate[k] > command_nm[k]) || (below && candidate[k] < command_nm[k]))
                candidate[k] = command_nm[k];
        }
        bool refused = false;
        if constexpr (kInputs <= 3) {
            int64_t violation = -1;  // of the pose so far; computed only once a cable moves (a still cable is kept)
            for (int k = 0; k < kInputs; ++k) {
                if (candidate[k] == command_nm[k]) continue;
                if (violation < 0) violation = region_violation(region, command_nm);
                const int32_t before = command_nm[k];
                command_nm[k] = candidate[k];
                const int64_t v = region_violation(region, command_nm);
                if (v <= violation) {
                    violation = v;
                } else {
                    command_nm[k] = before;
                    refused = true;
                }
            }
        } else {
            step_region_incremental(region, candidate, command_nm, &refused);
        }
        for (int k = 0; k < kInputs; ++k) offset_nm_[k] = sat32(int64_t(command_nm[k]) - setpoint_nm[k]);
        return flags | (refused ? kGuardRegion : 0);
    }

    const int32_t* offset_nm() const { return offset_nm_; }

private:
    // The region guard for more than three cables: the same decisions from the change of the violation over the
    // faces each move touches (whole re-evaluations grow as n^2; at three cables they are the shorter code).
    static void step_region_incremental(const Region& region, const int32_t candidate[kInputs],
                                        int32_t command_nm[kInputs], bool* refused) {
        bool projected = false;  // the pose's face projections, found once a cable moves (a still cable is kept)
        int64_t proj[kRegionFaces];
        // a move is kept when the violation does not grow (host.fixedpoint.region_guard's v <= violation): the
        // exact change over the faces it touches decides the same
#pragma GCC unroll 8
        for (int k = 0; k < kInputs; ++k) {
            if (candidate[k] == command_nm[k]) continue;
            if (!projected) {
                region_project(command_nm, proj);
                projected = true;
            }
            const int64_t delta = int64_t(candidate[k]) - command_nm[k];
            if (region_move_change(region, proj, k, delta, false) <= 0) {
                region_move_change(region, proj, k, delta, true);
                command_nm[k] = candidate[k];
            } else {
                *refused = true;
            }
        }
    }

    int32_t offset_nm_[kInputs] = {};
};

}  // namespace tc
