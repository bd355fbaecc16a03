// What every firmware image compiles in: the default weights and the firmware version (one definition for all ports).
#pragma once

#include <stdint.h>

// firmware/weights/default_weights.h, written by `host export-weights`; a plain include by default, so the build
// notices a re-export (SCons cannot follow a macro include); TC_DEFAULT_WEIGHTS_HEADER picks another file
#ifdef TC_DEFAULT_WEIGHTS_HEADER
#include TC_DEFAULT_WEIGHTS_HEADER
#else
#include "default_weights.h"
#endif
#include "generated/formats.h"

namespace tc {
// The compiled-in weights when they drive this build's cable count. A build of another count compiles none in and
// boots without a model (the weights fault) until one of its count is uploaded.
inline constexpr bool kDefaultWeightsFit = kDefaultWeightsCables == kInputs;
inline const uint8_t* compiled_weights() { return kDefaultWeightsFit ? kDefaultWeights : nullptr; }
inline constexpr size_t kCompiledWeightsSize = kDefaultWeightsFit ? sizeof(kDefaultWeights) : 0;
}  // namespace tc

constexpr uint32_t kFirmwareVersion = (0u << 16) | (6u << 8) | 0u;  // 0.6.0
