#include "dem/neighbor/reorder.h"

#include <algorithm>
#include <cmath>
#include <cstdint>

namespace spreadlab::dem {

std::vector<std::size_t> CellOrder(const Particles& p, const Box& box, double cell_m) {
  const std::size_t n = p.size();
  auto spread_bits = [](std::uint64_t v) {  // bit b of v → bit 3b
    v &= 0x1fffff;
    v = (v | v << 32) & 0x1f00000000ffffULL;
    v = (v | v << 16) & 0x1f0000ff0000ffULL;
    v = (v | v << 8) & 0x100f00f00f00f00fULL;
    v = (v | v << 4) & 0x10c30c30c30c30c3ULL;
    v = (v | v << 2) & 0x1249249249249249ULL;
    return v;
  };
  std::vector<std::uint64_t> key(n);
  for (std::size_t i = 0; i < n; ++i) {
    std::uint64_t k = 0;
    for (int a = 0; a < 3; ++a) {
      const double c = std::floor((p.x[i][a] - box.lo[a]) / cell_m);
      k |= spread_bits(static_cast<std::uint64_t>(std::clamp(c + 1.0, 0.0, 2097151.0))) << a;
    }
    key[i] = k;
  }
  std::vector<std::size_t> perm(n);
  for (std::size_t i = 0; i < n; ++i) perm[i] = i;
  std::sort(perm.begin(), perm.end(), [&](std::size_t a, std::size_t b) {
    return key[a] != key[b] ? key[a] < key[b] : p.id[a] < p.id[b];
  });
  bool identity = true;
  for (std::size_t i = 0; i < n && identity; ++i) identity = perm[i] == i;
  if (identity) perm.clear();
  return perm;
}

}  // namespace spreadlab::dem
