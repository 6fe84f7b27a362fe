#pragma once
// When the engine's loops run on threads.

#include <cstddef>

namespace spreadlab::dem {

// Below this many particles a step is too short for threads to pay off (parallel regions
// would cost more than they save), so the loops run on one thread.
constexpr std::size_t kParallelMin = 256;

}  // namespace spreadlab::dem
