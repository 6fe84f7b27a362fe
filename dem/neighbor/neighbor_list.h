#pragma once
// The neighbour search: a cell grid over the particles, and from it the half neighbour list —
// every pair within r_i + r_j + reach (the contact range plus a skin), each pair once, in the
// row of its lower index, rows ascending (CSR). The list is the same for any thread count: the
// pairs are found in parts handed out to threads as they come free, then sorted into rows.

#include <array>
#include <cstdint>
#include <vector>

#include "dem/box_image.h"
#include "dem/particles.h"

namespace spreadlab::dem {

// A half neighbour list: particle i's partners, all of higher index and ascending, are
// partners[start[i] .. start[i + 1]). Empty `start`: no list (its histories are stashed).
struct NeighborRows {
  std::vector<std::int64_t> start, partners;
};

// What a search is asked for.
struct SearchRequest {
  double reach_m = 0;          // the list's reach beyond r_i + r_j (contact range + skin)
  double contact_extra_m = 0;  // the contact range beyond r_i + r_j, for the rows' near counts
  // Per particle, non-zero if frozen (null: none is): pairs of two frozen particles are left out.
  const std::uint8_t* frozen = nullptr;
  bool wide = false;  // test candidates eight at a time (AVX-512)
};

// The search, with its work arrays kept from build to build (no fresh pages to fault in).
class NeighborSearch {
 public:
  // Builds `rows` for the particles, and per particle the count of its row's partners within
  // contact range now (`near`, for the force loop's work estimate). Throws InputError if there
  // are more particles than the list can index (2^32).
  void Build(const Particles& p, const BoxImage& image, const SearchRequest& request,
             NeighborRows& rows, std::vector<std::uint32_t>& near);

 private:
  // The grid: cells of at least h along each axis over the box (periodic axes) or the
  // particles' extent (closed ones), at most 16 cells per particle.
  struct Grid {
    std::array<double, 3> lo{}, len{}, cell{};
    std::array<int, 3> nc{};
    // The cell index of x along axis a; outside the grid (and for NaN), the nearest edge cell.
    // (Truncation is the floor here (u ≥ 0) and needs no library call.)
    [[gnu::always_inline]] int CellOf(const Vec3& x, int a) const {
      const double u = (x[a] - lo[a]) / cell[a];
      return u >= 0 ? (u < nc[a] ? static_cast<int>(u) : nc[a] - 1) : 0;
    }
    std::size_t Cells() const { return static_cast<std::size_t>(nc[0]) * nc[1] * nc[2]; }
  };
  void FitGrid(const Particles& p, const BoxImage& image, double reach);
  void Bin(const Particles& p, const std::uint8_t* frozen);
  void ScanPart(std::size_t part, const Particles& p, const BoxImage& image,
                const SearchRequest& request);
  void SortIntoRows(const Particles& p, const BoxImage& image, double contact_extra,
                    NeighborRows& rows, std::vector<std::uint32_t>& near);

  Grid grid_;
  std::vector<double> radii_;              // the radii, reordered to find their 90th percentile
  std::vector<double> sx_, sy_, sz_, sr_;  // positions and radii in cell order
  std::vector<double> cell_max_r_;         // per cell, its largest radius (0 if empty)
  // Per cell, the first place of its particles in cell order (cell_start_), and of those that
  // move (move_start_, only with particles frozen); the particle at each place (in_cell_) and
  // each particle's cell (cell_of_).
  std::vector<std::int64_t> cell_start_, move_start_, in_cell_;
  std::vector<std::size_t> cell_of_;
  std::vector<std::int64_t> fill_, row_end_;
  std::vector<std::size_t> part_begin_;                 // particles of each part of the scan
  std::vector<std::vector<std::uint64_t>> part_pairs_;  // per part, (lower << 32 | higher)
};

}  // namespace spreadlab::dem
