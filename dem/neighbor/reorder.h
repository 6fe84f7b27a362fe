#pragma once
// The particles' order for memory locality: by cell along a Morton (Z-order) curve, so that
// neighbouring cells stay close in memory whatever the shape of the domain (a row-major key
// puts the cells above a particle in a wide, flat bed a whole layer of cells away).

#include <cstddef>
#include <vector>

#include "dem/particles.h"

namespace spreadlab::dem {

// The permutation that sorts the particles by the Morton key of their cell (cells of size
// `cell_m` from box.lo, coordinates clamped to 21 bits per axis), then by id: particle perm[k]
// goes to place k. Empty if the particles are in that order already.
std::vector<std::size_t> CellOrder(const Particles& p, const Box& box, double cell_m);

}  // namespace spreadlab::dem
