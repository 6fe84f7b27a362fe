#include "dem/tool.h"

#include <algorithm>
#include <cmath>

#include "layer/enum_names.h"
#include "layer/error.h"

namespace spreadlab::dem {

namespace {

// Height of the polygon profiles above their lowest point: far above any particle.
constexpr double kProfileHeight = 20e-3;

}  // namespace

namespace {
constexpr EnumNames<ToolShape, 5> kToolShapeNames = {{{ToolShape::kBlade45, "blade45"},
                                                      {ToolShape::kBlade90, "blade90"},
                                                      {ToolShape::kVBlade, "vblade"},
                                                      {ToolShape::kVBladeRigid, "vblade_rigid"},
                                                      {ToolShape::kCylinder, "cylinder"}}};
}  // namespace

std::string ToString(ToolShape shape) { return NameOf(kToolShapeNames, shape); }

ToolShape ParseToolShape(const std::string& text, const std::string& what) {
  if (const auto s = ValueNamed(kToolShapeNames, text)) return *s;
  throw InputError(what + ": tool '" + text + "' is not " + NameList(kToolShapeNames));
}

void ToolOptions::Check() const {
  auto need = [](bool ok, const std::string& message) {
    if (!ok) throw InputError(message);
  };
  need(gap_m > 0 && gap_m <= 10e-3, "tool.gap_um must be in (0, 10000] µm");
  need(speed_m_s > 0 && speed_m_s <= 10, "tool.speed_mm_s must be in (0, 10000] mm/s");
  need(thickness_m > 0 && thickness_m <= 0.1, "tool.thickness_um must be in (0, 1e5] µm");
  need(cord_side_m > 0 && cord_side_m <= 0.1, "tool.cord_side_um must be in (0, 1e5] µm");
  need(corner_radius_m >= 0 && corner_radius_m < 0.25 * cord_side_m,
       "tool.corner_radius_um must be in [0, cord_side/4)");
  need(cylinder_radius_m > 0 && cylinder_radius_m <= 0.5,
       "tool.cylinder_radius_um must be in (0, 5e5] µm");
  need(modulus_pa > 0 && modulus_pa < 1e12, "tool.modulus_mpa must be in (0, 1e6) MPa");
  need(modulus_scale > 0 && modulus_scale <= 1e3, "tool.modulus_scale must be in (0, 1000]");
  need(free_length_m > 0 && free_length_m <= 0.1, "tool.free_length_um must be in (0, 1e5] µm");
  need(strip_thickness_m > 0 && strip_thickness_m <= 0.1,
       "tool.strip_thickness_um must be in (0, 1e5] µm");
  need(rubber_density_kg_m3 > 0 && rubber_density_kg_m3 < 1e5,
       "tool.rubber_density must be in (0, 1e5) kg/m³");
  need(slice_width_m > 0 && slice_width_m <= 0.1, "tool.slice_width_um must be in (0, 1e5] µm");
  need(edge_damping_ratio >= 0 && edge_damping_ratio <= 10,
       "tool.edge_damping_ratio must be in [0, 10]");
}

ToolProfile::ToolProfile(const ToolOptions& o) {
  const double g = o.gap_m, top = o.gap_m + kProfileHeight;
  switch (o.shape) {
    case ToolShape::kBlade45:
      v_ = {{0, g}, {0, top}, {-o.thickness_m, top}, {-o.thickness_m, g + o.thickness_m}};
      break;
    case ToolShape::kBlade90:
      v_ = {{0, g}, {0, top}, {-o.thickness_m, top}, {-o.thickness_m, g}};
      break;
    case ToolShape::kVBlade:
    case ToolShape::kVBladeRigid: {
      // The square eroded by the corner radius (then dilated by it): its lowest corner at
      // gap + radius, so that the rounded corner's lowest point is at the gap.
      round_m_ = o.corner_radius_m;
      const double h = (o.cord_side_m - 2 * round_m_) / std::sqrt(2.0);
      const double b = g + round_m_;
      v_ = {{0, b}, {h, b + h}, {0, b + 2 * h}, {-h, b + h}};
      break;
    }
    case ToolShape::kCylinder:
      circle_ = true;
      radius_ = o.cylinder_radius_m;
      centre_ = {0, g + radius_};
      break;
  }
  for (std::size_t k = 0; k < v_.size(); ++k) {
    const Eigen::Vector2d e = v_[(k + 1) % v_.size()] - v_[k];
    n_.push_back(Eigen::Vector2d(e.y(), -e.x()).normalized());
  }
  if (circle_) {
    for (int a = 0; a < 2; ++a) {
      box_lo_[a] = centre_[a] - radius_;
      box_hi_[a] = centre_[a] + radius_;
    }
  } else {
    for (int a = 0; a < 2; ++a) {
      box_lo_[a] = box_hi_[a] = v_[0][a];
      for (const Eigen::Vector2d& v : v_) {
        box_lo_[a] = std::min(box_lo_[a], v[a]);
        box_hi_[a] = std::max(box_hi_[a], v[a]);
      }
      box_lo_[a] -= round_m_;
      box_hi_[a] += round_m_;
    }
  }
}

double ToolProfile::LowerBound(double x, double z) const {
  const Eigen::Vector2d p(x, z);
  if (circle_) return (p - centre_).norm() - radius_;
  double h = -std::numeric_limits<double>::infinity();
  for (std::size_t k = 0; k < v_.size(); ++k) h = std::max(h, n_[k].dot(p - v_[k]));
  return h - round_m_;
}

ProfilePoint ToolProfile::Distance(double x, double z) const {
  const Eigen::Vector2d p(x, z);
  ProfilePoint out;
  if (circle_) {
    const Eigen::Vector2d d = p - centre_;
    const double len = d.norm();
    out.distance = len - radius_;
    const Eigen::Vector2d n = len > 0 ? Eigen::Vector2d(d / len) : Eigen::Vector2d(0, -1);
    out.nx = n.x();
    out.nz = n.y();
    out.radius_m = radius_;
    return out;
  }
  std::size_t kmax = 0;
  double hmax = -std::numeric_limits<double>::infinity();
  for (std::size_t k = 0; k < v_.size(); ++k) {
    const double h = n_[k].dot(p - v_[k]);
    if (h > hmax) {
      hmax = h;
      kmax = k;
    }
  }
  if (hmax <= 0) {  // inside the (eroded) polygon: the nearest face
    out.distance = hmax - round_m_;
    out.nx = n_[kmax].x();
    out.nz = n_[kmax].y();
    return out;
  }
  // Outside: the nearest point of the boundary, on an edge or at a corner.
  double best = std::numeric_limits<double>::infinity();
  Eigen::Vector2d q_best = v_[0];
  bool corner = false;
  for (std::size_t k = 0; k < v_.size(); ++k) {
    const Eigen::Vector2d a = v_[k], e = v_[(k + 1) % v_.size()] - a;
    const double t = std::clamp((p - a).dot(e) / e.squaredNorm(), 0.0, 1.0);
    const Eigen::Vector2d q = a + t * e;
    const double d = (p - q).norm();
    if (d < best) {
      best = d;
      q_best = q;
      corner = t == 0.0 || t == 1.0;
    }
  }
  out.distance = best - round_m_;
  const Eigen::Vector2d n = best > 0 ? Eigen::Vector2d((p - q_best) / best) : n_[kmax];
  out.nx = n.x();
  out.nz = n.y();
  out.radius_m = corner ? round_m_ : 0.0;
  return out;
}

double ToolProfile::BackExtent(double z_top) const {
  if (circle_) return FrontExtent(z_top);  // symmetric about X = 0
  // The mirror image of the polygon, clockwise then; its front is this one's back.
  ToolProfile m = *this;
  for (Eigen::Vector2d& v : m.v_) v.x() = -v.x();
  return m.FrontExtent(z_top);
}

double ToolProfile::FrontExtent(double z_top) const {
  if (circle_) {
    const double dz = centre_.y() - z_top;
    if (dz <= 0) return radius_;
    return dz < radius_ ? std::sqrt(radius_ * radius_ - dz * dz) : 0.0;
  }
  // The polygon clipped to Z ≤ z_top + round, then dilated: at least the largest X of the
  // rounded solid below z_top (exact for flat faces, at most the rounding radius over).
  const double zc = z_top + round_m_;
  double xmax = -std::numeric_limits<double>::infinity();
  for (std::size_t k = 0; k < v_.size(); ++k) {
    const Eigen::Vector2d a = v_[k], b = v_[(k + 1) % v_.size()];
    if (a.y() <= zc) xmax = std::max(xmax, a.x());
    if ((a.y() - zc) * (b.y() - zc) < 0) {
      const double t = (zc - a.y()) / (b.y() - a.y());
      xmax = std::max(xmax, a.x() + t * (b.x() - a.x()));
    }
  }
  if (!std::isfinite(xmax)) return 0.0;  // the solid lies wholly above z_top
  return xmax + round_m_;
}

Tool::Tool(const ToolOptions& o, double x_start_m, double width_y_m, double y0)
    : options(o), profile(o), x_m(x_start_m), y0_m(y0) {
  o.Check();
  if (!o.compliant()) return;
  const auto n = static_cast<std::size_t>(std::max(1.0, std::round(width_y_m / o.slice_width_m)));
  slice_width_m = width_y_m / static_cast<double>(n);
  u.assign(n, 0.0);
  u_dot.assign(n, 0.0);
  f_b.assign(n, 0.0);
  const double e = o.modulus_pa * o.modulus_scale, t = o.strip_thickness_m, l = o.free_length_m;
  k_slice = e * slice_width_m * t * t * t / (4 * l * l * l);
  m_slice = 33.0 / 140.0 * o.rubber_density_kg_m3 * slice_width_m * t * l;
  c_slice = 2 * o.edge_damping_ratio * std::sqrt(k_slice * m_slice);
}

Eigen::Vector2d Tool::BendDirection() { return Eigen::Vector2d(-1, 1) / std::sqrt(2.0); }

std::size_t Tool::Slice(double y) const {
  if (u.empty()) return 0;
  const double s = std::floor((y - y0_m) / slice_width_m);
  return static_cast<std::size_t>(std::clamp(s, 0.0, static_cast<double>(u.size() - 1)));
}

ProfilePoint Tool::Contact(double x, double y, double z) const {
  double px = x - x_m, pz = z;
  if (!u.empty()) {
    const double d = u[Slice(y)];
    const Eigen::Vector2d b = BendDirection();
    px -= d * b.x();
    pz -= d * b.y();
  }
  return profile.Distance(px, pz);
}

Eigen::Vector3d Tool::SurfaceVelocity(std::size_t s) const {
  Eigen::Vector3d v(active ? options.speed_m_s : 0.0, 0, 0);
  if (!u.empty()) {
    const Eigen::Vector2d b = BendDirection();
    v += u_dot[s] * Eigen::Vector3d(b.x(), 0, b.y());
  }
  return v;
}

void Tool::HalfKick(double dt) {
  for (std::size_t s = 0; s < u.size(); ++s) {
    u_dot[s] += 0.5 * dt * (f_b[s] - k_slice * u[s] - c_slice * u_dot[s]) / m_slice;
  }
}

void Tool::Drift(double dt) {
  if (!active) return;
  for (std::size_t s = 0; s < u.size(); ++s) {
    u[s] += dt * u_dot[s];
    max_deflection_m = std::max(max_deflection_m, std::abs(u[s]));
  }
  x_m += dt * options.speed_m_s;
  if (x_m >= x_stop_m) active = false;
}

void Tool::CheckStep(double dt) const {
  if (u.empty()) return;
  const double omega = std::sqrt(k_slice / m_slice);
  const double zeta = c_slice / (2 * std::sqrt(k_slice * m_slice));
  const double limit = 0.5 * 2 * (std::sqrt(1 + zeta * zeta) - zeta) / omega;
  if (dt > limit) {
    throw InputError("the compliant edge's slices (k = " + std::to_string(k_slice) +
                     " N/m, m = " + std::to_string(m_slice) + " kg) need a time step below " +
                     std::to_string(limit) +
                     " s; lower tool.modulus_scale or raise tool.slice_width_um");
  }
}

}  // namespace spreadlab::dem
