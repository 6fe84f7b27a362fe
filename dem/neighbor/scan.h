#pragma once
// The candidate test of the neighbour search: which particles of a few contiguous ranges of the
// cell-sorted copies pair with one particle. Eight candidates at a time where the CPU has
// AVX-512 (the same IEEE operations in the same order, so the same pairs).

#include <cstddef>
#include <cstdint>

namespace spreadlab::dem {

// The cell-sorted copies the neighbour search reads, and one contiguous range of them to test
// against particle i, shifted by the range's periodic image.
struct ScanSource {
  const double *x, *y, *z, *r;
  const std::int64_t* id;  // the particle at each place
};
struct ScanRange {
  std::size_t begin, end;
  double shx, shy, shz;
};
struct ScanParticle {
  std::uint64_t i;
  double x, y, z, r, extra;    // its centre, radius and the reach beyond contact
  const std::uint8_t* frozen;  // if i is frozen (its partners must move), else null
};

// Appends to out[used ..] the pairs of particle p with the candidates of ranges[0, count) that
// are no larger (by the higher index between equal radii) and within r_i + r_j + extra, as
// (lower index << 32 | higher); returns the new count. Without branches on the outcome (most
// candidates are larger or out of reach): each pair is written and kept only if it passes.
// Room: out must hold used + the ranges' candidates + 8.
// Inline: it runs once per frozen particle at each rebuild (and for every particle on a CPU
// without AVX-512), from the search's loop.
inline std::size_t ScanCandidates(const ScanSource& src, const ScanRange* ranges, int count,
                                  const ScanParticle& p, std::uint64_t* out, std::size_t used) {
  for (int k = 0; k < count; ++k) {
    const ScanRange& g = ranges[k];
    for (std::size_t q = g.begin; q < g.end; ++q) {
      const auto j = static_cast<std::uint64_t>(src.id[q]);
      const double ex = src.x[q] - p.x + g.shx, ey = src.y[q] - p.y + g.shy,
                   ez = src.z[q] - p.z + g.shz;
      const double rj = src.r[q];
      const double lim = p.r + rj + p.extra;
      bool keep =
          ((rj < p.r) | ((rj == p.r) & (j > p.i))) & (ex * ex + ey * ey + ez * ez < lim * lim);
      if (p.frozen) keep = keep && !p.frozen[j];  // neither moves nor feels the other
      out[used] = j > p.i ? (p.i << 32 | j) : (j << 32 | p.i);
      used += keep ? 1 : 0;
    }
  }
  return used;
}
// The same, eight at a time (AVX-512; else ScanCandidates). Not for a frozen particle.
std::size_t ScanCandidatesV4(const ScanSource& src, const ScanRange* ranges, int count,
                             const ScanParticle& p, std::uint64_t* out, std::size_t used);

}  // namespace spreadlab::dem
