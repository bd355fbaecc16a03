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

constexpr uint32_t kFirmwareVersion = (0u << 16) | (6u << 8) | 0u;  // 0.6.0
