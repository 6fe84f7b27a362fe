#pragma once
// Tangential and rolling parts of the contact law (DESIGN.md, "DEM"). Both are spring-dashpots
// on a history vector that lives in the tangent plane of the contact and is carried from step to
// step by the caller (deleted as soon as the gap opens); each call rotates it into the current
// tangent plane (keeping its length), adds the step's displacement, and caps the force.
//
// Tangential: spring k_T = κ k_N with κ = (1 − ν)/(1 − ν/2), dashpot d_T (same form as the
// normal one, from the restitution). The total force — spring plus dashpot — is capped at
// μ |F_N| (F_N the contact force without adhesion); on slip the history is reset so that the
// spring alone gives the capped force (the Coulomb limit).
// Rolling: a pseudo-force on the relative rolling velocity v_r = r_eff (ω_i − ω_j) × n, capped
// at μ_R |F_N| (F_N again without adhesion — our reading of the source), so that the resisting
// torque r_eff n × F_r is at most μ_R r_eff |F_N|. SI units; Eigen vectors.

#include <Eigen/Core>
#include <Eigen/Geometry>  // cross products
#include <cmath>

namespace spreadlab::dem::contact {

using Vec3 = Eigen::Vector3d;

inline double TangentialStiffnessRatio(double poisson) {
  return (1.0 - poisson) / (1.0 - 0.5 * poisson);
}

// Projects `history` onto the plane normal to `n` (unit), keeping its length. The rescale is
// 1/√(1 − x) with x = (h·n)²/|h|²; the normal turns little in a step, so x is tiny and the
// series 1 + x/2 + 3x²/8 (error below 0.32 x³ < 4e-19 for x < 1e-6) replaces the square root
// and the division; larger turns take the exact form.
inline void RotateIntoTangentPlane(Vec3& history, const Vec3& n) {
  const double len2 = history.squaredNorm();
  if (len2 == 0.0) return;
  const double along = history.dot(n);
  history -= along * n;
  const double x = along * along / len2;
  if (x < 1e-6) {
    history *= 1.0 + x * (0.5 + 0.375 * x);
  } else {
    const double proj2 = history.squaredNorm();
    if (proj2 > 0.0) history *= std::sqrt(len2 / proj2);
  }
}

struct SpringDashpotCap {
  double stiffness = 0.0;    // N/m
  double damping = 0.0;      // N s/m
  double coefficient = 0.0;  // μ (tangential) or μ_R (rolling)
};

struct CappedForce {
  Vec3 force = Vec3::Zero();  // on particle i
  bool capped = false;        // sliding (or rolling beyond the spring's hold)
};

// One step of a capped spring-dashpot on the history `spring` (m), driven by the relative
// velocity `v` (m/s, in the tangent plane) over `dt`, with the cap coefficient × normal_force.
inline CappedForce CappedSpringDashpot(Vec3& spring, const Vec3& n, const Vec3& v, double dt,
                                       const SpringDashpotCap& p, double normal_force) {
  RotateIntoTangentPlane(spring, n);
  spring += v * dt;
  CappedForce out;
  out.force = -p.stiffness * spring - p.damping * v;
  const double cap = p.coefficient * std::abs(normal_force);
  const double f2 = out.force.squaredNorm();
  if (f2 > cap * cap) {
    out.force *= cap / std::sqrt(f2);
    out.capped = true;
    spring = p.stiffness > 0 ? Vec3(out.force * (-1.0 / p.stiffness)) : Vec3::Zero();  // Coulomb
  }
  return out;
}

// Tangential velocity of the contact point of i relative to j: v_rel − (v_rel·n)n with
// v_rel = v_i − v_j + (r_i ω_i + r_j ω_j) × n  (n from i to j, the contact point at r_i n).
inline Vec3 TangentialVelocity(const Vec3& v_i, const Vec3& v_j, const Vec3& w_i, const Vec3& w_j,
                               double r_i, double r_j, const Vec3& n) {
  const Vec3 v_rel = v_i - v_j + (r_i * w_i + r_j * w_j).cross(n);
  return v_rel - v_rel.dot(n) * n;
}

inline Vec3 RollingVelocity(const Vec3& w_i, const Vec3& w_j, double r_eff, const Vec3& n) {
  return r_eff * (w_i - w_j).cross(n);
}

// Torque on i from a rolling pseudo-force F_r acting with lever r_eff along n.
inline Vec3 RollingTorque(const Vec3& rolling_force, double r_eff, const Vec3& n) {
  return r_eff * n.cross(rolling_force);
}

}  // namespace spreadlab::dem::contact
