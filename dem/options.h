#pragma once
// The parameters of a DEM run (SI units inside; DESIGN.md's defaults) and the time step they
// allow. t₀ = √(m_min / k_N) and dt = f·t₀ with the safety factor f (default 0.165). The
// critical step of velocity Verlet for a damped linear contact is 2(√(1 + ζ²) − ζ)/ω, ζ the
// damping ratio; the fastest mode is the tangential/rotational one of the lightest pair,
// ω_t² = k_T (1/m_eff)(1 + m_eff r²/I_eff) = 3.5 k_T / m_eff for two equal spheres, above the
// normal ω_n² = k_N / m_eff. A step above the limit is refused with the limit in the message.

#include <string>

#include <Eigen/Core>

namespace spreadlab::dem {

enum class DampingModel {
  kSource,    // d = 2|ln e| √(k m / (ln²e + π²)): the source's; realises more than e (clip)
  kRealised,  // the damping whose clipped contact realises e
};

struct DemOptions {
  double stiffness_n_m = 0.34;  // normal penalty stiffness k_N, N/m
  double restitution = 0.4;     // e that sets the dashpots
  DampingModel damping = DampingModel::kSource;
  bool tangential_damping = true;  // the tangential dashpot (off: spring only, for the ODE check)
  double friction = 0.4;           // μ
  double rolling_friction = 0.07;  // μ_R; 0 = no rolling term at all
  double poisson = 0.342;          // sets k_T = κ k_N, κ = (1 − ν)/(1 − ν/2)
  double rolling_stiffness_ratio = 1.0;  // k_R / k_T (an assumption; the source gives none)
  double surface_energy_j_m2 = 0.0;      // γ; 0 = no adhesion pass, no enlarged search radius
  double hamaker_j = 4e-19;              // A (assumed for Ti)
  double adhesion_cutoff_m = 1e-6;       // range of the van der Waals tail
  double density_kg_m3 = 4430.0;
  Eigen::Vector3d gravity{0.0, 0.0, -9.81};  // m/s²
  double dt_factor = 0.165;                  // f in dt = f·t₀
  double dt_s = 0.0;                         // explicit step; 0 = f·t₀
  // Neighbour-list skin: any skin gives the same forces, so this is a speed setting only; 6 µm
  // settles a Ti-6Al-4V bed fastest (bench/NOTES.md, "Skin").
  double skin_m = 6e-6;
  int sort_interval = 25;  // reorder the particles by cell every this many rebuilds; 0 = never

  void Check() const;  // throws InputError naming the bad field and its range
};

// The damping ratio ζ = d / (2√(k m)) the options give to a contact (independent of m).
double DampingRatio(const DemOptions& o);
// The tangential spring k_T = κ k_N, κ = (1 − ν) / (1 − ν/2) (N/m).
double TangentialStiffness(const DemOptions& o);

struct TimeStep {
  double t0_s = 0;        // √(m_min / k_N)
  double dt_s = 0;        // the step used
  double critical_s = 0;  // the stability limit (pair of the lightest particles)
};

// Throws InputError if an explicit dt_s exceeds the critical step (the message gives it).
TimeStep ChooseTimeStep(const DemOptions& o, double min_radius_m);

}  // namespace spreadlab::dem
