#pragma once
// The particles as structure-of-arrays, and the domain they move in: a box with periodic axes
// and plane walls.

#include <array>
#include <cstdint>
#include <vector>

#include <Eigen/Core>

namespace spreadlab::dem {

using Vec3 = Eigen::Vector3d;

struct Particles {
  std::vector<Vec3> x, v, w;               // position (m), velocity (m/s), angular velocity (rad/s)
  std::vector<Vec3> f, t;                  // force (N), torque (N m) of the last evaluation
  std::vector<Vec3> f_ext;                 // applied external force (N), e.g. a pull-off ramp
  std::vector<double> r, m, inv_m, inv_i;  // radius, mass, 1/mass, 1/moment of inertia
  std::vector<std::int64_t> id;            // stable identity (for messages and outputs)
  std::size_t size() const { return r.size(); }
  // Appends a sphere at rest (no spin) of `radius` (m) and `density` (kg/m³), with the next id.
  void Add(const Vec3& position, const Vec3& velocity, double radius, double density);
  // Calls f on every per-particle array (to reorder or compact them all alike).
  template <typename Fn>
  void ForEachArray(Fn&& fn) {
    fn(x);
    fn(v);
    fn(w);
    fn(f);
    fn(t);
    fn(f_ext);
    fn(r);
    fn(m);
    fn(inv_m);
    fn(inv_i);
    fn(id);
  }
};

// A plane wall: points with n·x = offset, n the unit normal into the domain; it may move.
struct Plane {
  Vec3 normal{0, 0, 1};
  double offset = 0.0;
  Vec3 velocity = Vec3::Zero();
};

struct Box {
  Vec3 lo = Vec3::Zero(), hi = Vec3::Ones();  // m
  std::array<bool, 3> periodic{false, false, false};
};

// The doubles of an array of vectors (3 per vector, contiguous), or null for an empty one: the
// hot loops index them as plain doubles (an Eigen store may alias anything, a double store
// only doubles).
static_assert(sizeof(Vec3) == 3 * sizeof(double), "Vec3 holds its 3 doubles and nothing else");
inline double* Flat(std::vector<Vec3>& a) { return a.empty() ? nullptr : a.data()->data(); }

}  // namespace spreadlab::dem
