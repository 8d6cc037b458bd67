/// @file python/drift_py.h
/// @brief A DriftFrame as a Python dict, for the simulation's binding.
#pragma once

#include "drift.h"

#include <nanobind/nanobind.h>

namespace snowpipe::py {
nanobind::dict drift_frame_dict(const DriftFrame& frame);
}
