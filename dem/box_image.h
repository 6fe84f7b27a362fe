#pragma once
// Positions in a box with periodic axes: folding a position back into the box, and the minimum
// image of a difference. Inline: both run per particle or per pair in the hot loops.

#include <array>
#include <cmath>
#include <limits>

#include "dem/particles.h"

namespace spreadlab::dem {

struct BoxImage {
  Box box;
  // Per axis: the box length, and half of it on a periodic axis (∞ on a closed one, so that no
  // difference is shifted there).
  std::array<double, 3> len{}, half{};

  BoxImage() = default;
  explicit BoxImage(const Box& b) : box(b) {
    for (int a = 0; a < 3; ++a) {
      len[a] = box.hi[a] - box.lo[a];
      half[a] = box.periodic[a] ? 0.5 * len[a] : std::numeric_limits<double>::infinity();
    }
  }

  // The shortest of d's periodic images. Positions are kept inside the box, so one shift
  // suffices (no library rounding call).
  [[gnu::always_inline]] Vec3 MinimumImage(Vec3 d) const {
    for (int a = 0; a < 3; ++a) {
      if (d[a] > half[a])
        d[a] -= len[a];
      else if (d[a] < -half[a])
        d[a] += len[a];
    }
    return d;
  }

  // x folded into the box along its periodic axes.
  [[gnu::always_inline]] void Wrap(Vec3& x) const {
    for (int a = 0; a < 3; ++a) {
      if (!box.periodic[a]) continue;
      // A step moves a particle by far less than the box: one shift, no library call; a
      // position further out (an initial position, or a runaway caught later by the state
      // check) is folded back.
      if (x[a] < box.lo[a])
        x[a] += len[a];
      else if (x[a] >= box.hi[a])
        x[a] -= len[a];
      if (x[a] < box.lo[a] || x[a] >= box.hi[a])
        x[a] -= len[a] * std::floor((x[a] - box.lo[a]) / len[a]);
    }
  }
};

}  // namespace spreadlab::dem
