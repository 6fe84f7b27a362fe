#include "dem/particles.h"

#include <numbers>

namespace spreadlab::dem {

void Particles::Add(const Vec3& position, const Vec3& velocity, double radius, double density) {
  const double mass = 4.0 / 3.0 * std::numbers::pi * radius * radius * radius * density;
  x.push_back(position);
  v.push_back(velocity);
  w.push_back(Vec3::Zero());
  f.push_back(Vec3::Zero());
  t.push_back(Vec3::Zero());
  f_ext.push_back(Vec3::Zero());
  r.push_back(radius);
  m.push_back(mass);
  inv_m.push_back(1.0 / mass);
  inv_i.push_back(1.0 / (0.4 * mass * radius * radius));
  id.push_back(static_cast<std::int64_t>(id.size()));
}

}  // namespace spreadlab::dem
