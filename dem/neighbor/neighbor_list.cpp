#include "dem/neighbor/neighbor_list.h"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <limits>

#include "dem/neighbor/scan.h"
#include "dem/parallel.h"
#include "layer/error.h"

namespace spreadlab::dem {

void NeighborSearch::Build(const Particles& p, const BoxImage& image, const SearchRequest& request,
                           NeighborRows& rows, std::vector<std::uint32_t>& near) {
  const std::size_t n = p.size();
  if (n == 0) {
    rows.start.assign(1, 0);
    rows.partners.clear();
    near.clear();
    return;
  }
  if (n > 0xffffffffu) {
    throw InputError(
        "the scene has more than 2^32 particles, the most the neighbour list can index (it "
        "packs a pair's two indices into 64 bits): use fewer particles");
  }
  FitGrid(p, image, request.reach_m);
  Bin(p, request.frozen);
  // Each pair is found once, by its larger particle (by the higher index between equal radii):
  // a particle searches only as far as a partner no larger than itself can reach, 2 r_i +
  // reach instead of r_i + r_max + reach, a small fraction of the cells for most particles of
  // a wide size distribution. The pairs are collected per part of the particles, then sorted
  // into the rows of their lower particle: the same list whatever the thread count or the parts
  // each thread scanned.
#pragma omp parallel if (n >= kParallelMin)
  {
#pragma omp single
    {
      // Parts handed out to threads as they come free: a particle's scan costs from a few cell
      // visits (a frozen one among frozen ones) to hundreds of candidates, so equal counts of
      // particles are not equal work.
      const auto threads = static_cast<std::size_t>(omp_get_num_threads());
      const std::size_t parts = threads == 1 ? 1 : std::min<std::size_t>(16 * threads, n);
      part_pairs_.resize(parts);
      part_begin_.resize(parts + 1);
      for (std::size_t t = 0; t <= parts; ++t) part_begin_[t] = n * t / parts;
    }  // implicit barrier
#pragma omp for schedule(dynamic, 1)
    for (std::size_t t = 0; t < part_pairs_.size(); ++t) ScanPart(t, p, image, request);
  }
  SortIntoRows(p, image, request.contact_extra_m, rows, near);
}

void NeighborSearch::FitGrid(const Particles& p, const BoxImage& image, double reach) {
  const std::size_t n = p.size();
  double r_max = 0;
  for (double r : p.r) r_max = std::max(r_max, r);
  // Cells of 1.3 × (r_90 + r_max + reach), each particle searching as many cells around its
  // own as its reach (2 r_i + reach) needs. With a wide size distribution (r_max ≈ 2.6 × median
  // here) smaller cells would mean fewer candidates per partner but more cells and rows to
  // visit per particle; with the candidates tested eight at a time the visits cost more than
  // the candidates (bench/NOTES.md, "Cell size").
  radii_.assign(p.r.begin(), p.r.end());
  const auto q90 = radii_.begin() + static_cast<std::ptrdiff_t>((n - 1) * 9 / 10);
  std::nth_element(radii_.begin(), q90, radii_.end());
  double h = 1.3 * (*q90 + r_max + reach);
  // The grid spans the box along a periodic axis and the particles' extent along a closed one
  // (a spreading domain is mostly empty space above the plate and past the pile): fewer cells
  // to clear and count, and cells nearer the size asked for within the cap below.
  const Box& box = image.box;
  {
    Vec3 lo = Vec3::Constant(std::numeric_limits<double>::infinity()), hi = -lo;
    for (const Vec3& x : p.x) {
      lo = lo.cwiseMin(x);
      hi = hi.cwiseMax(x);
    }
    for (int a = 0; a < 3; ++a) {
      const bool whole = box.periodic[a] || !(lo[a] <= hi[a]);  // (NaN: the state check says)
      grid_.lo[a] = whole ? box.lo[a] : lo[a];
      grid_.len[a] = whole ? box.hi[a] - box.lo[a] : std::max(hi[a] - lo[a], h);
    }
  }
  for (;;) {
    std::size_t total = 1;
    for (int a = 0; a < 3; ++a) {
      const double len = grid_.len[a];
      grid_.nc[a] = std::max(1, std::min(1024, static_cast<int>(len / h)));
      grid_.cell[a] = len / grid_.nc[a];
      total *= static_cast<std::size_t>(grid_.nc[a]);
    }
    if (total <= std::max<std::size_t>(64, 16 * n)) break;
    h *= 1.25;
  }
}

void NeighborSearch::Bin(const Particles& p, const std::uint8_t* frozen) {
  const std::size_t n = p.size();
  const std::array<int, 3>& nc = grid_.nc;
  const std::size_t ncell = grid_.Cells();
  cell_start_.assign(ncell + 1, 0);
  in_cell_.resize(n);
  cell_of_.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    cell_of_[i] =
        (static_cast<std::size_t>(grid_.CellOf(p.x[i], 2)) * nc[1] + grid_.CellOf(p.x[i], 1)) *
            nc[0] +
        grid_.CellOf(p.x[i], 0);
    ++cell_start_[cell_of_[i] + 1];
  }
  for (std::size_t c = 0; c < ncell; ++c) cell_start_[c + 1] += cell_start_[c];
  // With particles frozen, the same count of those that move: a frozen particle's row holds
  // only partners that move, so it skips the cells where none does (most of a settled layer).
  if (frozen) {
    move_start_.assign(ncell + 1, 0);
    for (std::size_t i = 0; i < n; ++i) move_start_[cell_of_[i] + 1] += frozen[i] ? 0 : 1;
    for (std::size_t c = 0; c < ncell; ++c) move_start_[c + 1] += move_start_[c];
  }
  // A cell farther from x_i than r_i + its largest radius + reach holds no partner, and is not
  // scanned.
  cell_max_r_.assign(ncell, 0.0);
  for (std::size_t i = 0; i < n; ++i)
    cell_max_r_[cell_of_[i]] = std::max(cell_max_r_[cell_of_[i]], p.r[i]);
  fill_.assign(cell_start_.begin(), cell_start_.end() - 1);
  for (std::size_t i = 0; i < n; ++i)
    in_cell_[static_cast<std::size_t>(fill_[cell_of_[i]]++)] = static_cast<std::int64_t>(i);
  // Positions and radii in cell order, for the scan.
  sx_.resize(n);
  sy_.resize(n);
  sz_.resize(n);
  sr_.resize(n);
  for (std::size_t q = 0; q < n; ++q) {
    const auto j = static_cast<std::size_t>(in_cell_[q]);
    sx_[q] = p.x[j].x();
    sy_[q] = p.x[j].y();
    sz_[q] = p.x[j].z();
    sr_[q] = p.r[j];
  }
}

void NeighborSearch::ScanPart(std::size_t part, const Particles& p, const BoxImage& image,
                              const SearchRequest& request) {
  const Box& box = image.box;
  const std::array<int, 3>& nc = grid_.nc;
  const std::array<double, 3>& cell = grid_.cell;
  const double reach = request.reach_m;
  const std::uint8_t* const frozen = request.frozen;
  const ScanSource src{sx_.data(), sy_.data(), sz_.data(), sr_.data(), in_cell_.data()};
  std::vector<std::uint64_t>& buf = part_pairs_[part];
  std::size_t used = 0;  // entries of buf in use (buf.size() is its room)
  const std::size_t i_begin = part_begin_[part], i_end = part_begin_[part + 1];
  if (buf.size() < 8 * (i_end - i_begin)) buf.resize(8 * (i_end - i_begin));
  for (std::size_t i = i_begin; i < i_end; ++i) {
    const Vec3& xi = p.x[i];
    const int ci[3] = {grid_.CellOf(xi, 0), grid_.CellOf(xi, 1), grid_.CellOf(xi, 2)};
    const double ri = p.r[i];
    const double reach_i = 2 * ri + reach;  // (partners no larger)
    const bool frozen_i = frozen && frozen[i] != 0;
    // The ranges of candidates are collected, then tested in one call (eight at a time where
    // the CPU has AVX-512; a frozen particle's partners must also move, tested one by one).
    const ScanParticle sp{i, xi.x(), xi.y(), xi.z(), ri, reach, frozen_i ? frozen : nullptr};
    constexpr int kRanges = 32;
    ScanRange ranges[kRanges];
    int pending = 0;
    std::size_t waiting = 0;  // their candidates
    auto flush = [&] {
      used = request.wide && !frozen_i
                 ? ScanCandidatesV4(src, ranges, pending, sp, buf.data(), used)
                 : ScanCandidates(src, ranges, pending, sp, buf.data(), used);
      pending = 0;
      waiting = 0;
    };
    // Per axis and offset, the distance from x_i to the nearest face of that cell: cells
    // farther than the reach are not visited (about half of the cube of cells).
    constexpr int kMaxSpan = 8;
    int span[3];
    double gap2[3][2 * kMaxSpan + 1];
    for (int a = 0; a < 3; ++a) {
      span[a] = std::min(kMaxSpan, static_cast<int>(std::ceil(reach_i / cell[a])));
      const double u = (xi[a] - grid_.lo[a]) / cell[a] - ci[a];
      for (int o = -span[a]; o <= span[a]; ++o) {
        const double g = std::max(0.0, (o > 0 ? o - u : o < 0 ? u - o - 1 : 0.0) * cell[a]);
        gap2[a][o + kMaxSpan] = g * g;
      }
    }
    const double reach2 = reach_i * reach_i;
    // Per axis and offset, the cell in range and its image (the number of periods it was
    // shifted by), once per particle rather than once per row of cells; `usable` is false for
    // an image along a closed axis. No division: the offset is at most a few periods out.
    int cell_at[3][2 * kMaxSpan + 1], image_at[3][2 * kMaxSpan + 1];
    bool usable[3][2 * kMaxSpan + 1];
    for (int a = 0; a < 3; ++a) {
      for (int o = -span[a]; o <= span[a]; ++o) {
        int c = ci[a] + o, k = 0;
        while (c < 0) {
          c += nc[a];
          --k;
        }
        while (c >= nc[a]) {
          c -= nc[a];
          ++k;
        }
        cell_at[a][o + kMaxSpan] = c;
        image_at[a][o + kMaxSpan] = k;
        usable[a][o + kMaxSpan] = k == 0 || box.periodic[a];
      }
    }
    // The cells of one (y, z) row within reach are consecutive in x, and so are their members
    // in the cell-sorted copies: each row is scanned as one or a few (across the periodic
    // seam) contiguous ranges, with the image shift of the range added to the difference.
    for (int dz = -span[2]; dz <= span[2]; ++dz) {
      const double gz = gap2[2][dz + kMaxSpan];
      if (gz > reach2 || !usable[2][dz + kMaxSpan]) continue;
      const int cz = cell_at[2][dz + kMaxSpan];
      const double shz = image_at[2][dz + kMaxSpan] * (box.hi[2] - box.lo[2]);
      for (int dy = -span[1]; dy <= span[1]; ++dy) {
        const double gyz = gz + gap2[1][dy + kMaxSpan];
        if (gyz > reach2 || !usable[1][dy + kMaxSpan]) continue;
        const int cy = cell_at[1][dy + kMaxSpan];
        const double shy = image_at[1][dy + kMaxSpan] * (box.hi[1] - box.lo[1]);
        int dx_lo = -span[0], dx_hi = span[0];
        while (dx_lo <= dx_hi && gyz + gap2[0][dx_lo + kMaxSpan] > reach2) ++dx_lo;
        while (dx_hi >= dx_lo && gyz + gap2[0][dx_hi + kMaxSpan] > reach2) --dx_hi;
        if (dx_lo > dx_hi) continue;
        const std::size_t row = (static_cast<std::size_t>(cz) * nc[1] + cy) * nc[0];
        auto cell_reach2 = [&](int dx) {
          const double rr =
              ri +
              std::min(ri, cell_max_r_[row + static_cast<std::size_t>(cell_at[0][dx + kMaxSpan])]) +
              reach;
          return rr * rr;
        };
        while (dx_lo <= dx_hi && gyz + gap2[0][dx_lo + kMaxSpan] > cell_reach2(dx_lo)) ++dx_lo;
        while (dx_hi >= dx_lo && gyz + gap2[0][dx_hi + kMaxSpan] > cell_reach2(dx_hi)) --dx_hi;
        if (dx_lo > dx_hi) continue;
        const int k_lo = image_at[0][dx_lo + kMaxSpan], k_hi = image_at[0][dx_hi + kMaxSpan];
        for (int kx = k_lo; kx <= k_hi; ++kx) {
          if (kx != 0 && !box.periodic[0]) continue;
          const int a = std::max(ci[0] + dx_lo, kx * nc[0]) - kx * nc[0];
          const int b = std::min(ci[0] + dx_hi, kx * nc[0] + nc[0] - 1) - kx * nc[0];
          const double shx = kx * (box.hi[0] - box.lo[0]);
          const std::size_t c_lo = row + static_cast<std::size_t>(a);
          const std::size_t c_hi = row + static_cast<std::size_t>(b) + 1;
          if (frozen_i && move_start_[c_hi] == move_start_[c_lo]) continue;
          const auto q_begin = static_cast<std::size_t>(cell_start_[c_lo]);
          const auto q_end = static_cast<std::size_t>(cell_start_[c_hi]);
          if (q_begin == q_end) continue;
          if (pending == kRanges) flush();
          ranges[pending++] = {q_begin, q_end, shx, shy, shz};
          waiting += q_end - q_begin;
          if (used + waiting + 8 > buf.size()) buf.resize(2 * (used + waiting + 8));
        }
      }
    }
    flush();
  }
  buf.resize(used);
}

void NeighborSearch::SortIntoRows(const Particles& p, const BoxImage& image, double contact_extra,
                                  NeighborRows& rows, std::vector<std::uint32_t>& near) {
  const std::size_t n = p.size();
  std::vector<std::int64_t>& start = rows.start;
  std::vector<std::int64_t>& nbr = rows.partners;
  // The pairs into the rows of their lower particle (a counting sort by it) ...
  start.assign(n + 1, 0);
  for (const std::vector<std::uint64_t>& buf : part_pairs_) {
    for (const std::uint64_t key : buf) ++start[(key >> 32) + 1];
  }
  for (std::size_t i = 0; i < n; ++i) start[i + 1] += start[i];
  nbr.resize(static_cast<std::size_t>(start[n]));
  fill_.assign(start.begin(), start.end() - 1);
  for (const std::vector<std::uint64_t>& buf : part_pairs_) {
    for (const std::uint64_t key : buf)
      nbr[static_cast<std::size_t>(fill_[key >> 32]++)] =
          static_cast<std::int64_t>(key & 0xffffffffu);
  }
  // ... each row ascending, without repeats (with fewer cells along a periodic axis than the span
  // covers, offsets repeat cells), and how many of its partners are within contact range now:
  // the row's contacts to come, for the force loop's thread blocks.
  near.resize(n);
  row_end_.resize(n);
  bool repeats = false;
#pragma omp parallel for schedule(dynamic, 512) reduction(|| : repeats) if (n >= kParallelMin)
  for (std::size_t i = 0; i < n; ++i) {
    const auto first = nbr.begin() + start[i], last = nbr.begin() + start[i + 1];
    std::sort(first, last);
    const auto end = std::unique(first, last);
    repeats = repeats || end != last;
    row_end_[i] = end - nbr.begin();
    const Vec3& xi = p.x[i];
    const double ri = p.r[i];
    std::uint32_t count = 0;
    for (auto it = first; it != end; ++it) {
      const auto j = static_cast<std::size_t>(*it);
      const double lim = ri + p.r[j] + contact_extra;
      count += image.MinimumImage(p.x[j] - xi).squaredNorm() < lim * lim ? 1 : 0;
    }
    near[i] = count;
  }
  if (repeats) {  // the rows closed up
    std::int64_t out = 0;
    for (std::size_t i = 0; i < n; ++i) {
      const std::int64_t b = start[i];
      start[i] = out;
      for (std::int64_t k = b; k < row_end_[i]; ++k)
        nbr[static_cast<std::size_t>(out++)] = nbr[static_cast<std::size_t>(k)];
    }
    start[n] = out;
    nbr.resize(static_cast<std::size_t>(out));
  }
}

}  // namespace spreadlab::dem
