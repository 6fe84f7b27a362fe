#pragma once
// Spreading tools as exact analytic solids: a profile in the x–z plane (x the spreading
// direction, the tool moving towards +x, z up from the plate), extruded across y. In the tool's
// own frame X = x − x_tool, and the lowest point of the tool is at Z = gap. A particle touches a
// tool at most once: its contact comes from the signed distance of the whole solid (DESIGN.md),
// with the outward normal at the nearest surface point and r_eff = r, or r·R/(r + R) where the
// nearest point lies on a rounded edge of radius R.
//
// Profiles (X = 0 at the front face or the lowest point):
//   blade45   steel knife edge: vertical front face X = 0 above Z = gap, the trailing underside
//             ground at 45° to a sharp edge at (0, gap), back face X = −thickness (2 mm). Which
//             side carries the bevel is our reading of "a 45° knife edge": the face towards the
//             powder is vertical, as on the 90° edge, so the two differ only in the bottom.
//   blade90   steel edge 2 mm thick: vertical faces X = 0 and X = −2 mm, flat bottom Z = gap,
//             sharp corners.
//   vblade    ½-inch (12.7 mm) square cord clamped with a corner down (faces at 45°), that
//             corner rounded with radius 224 µm; compliant (below). vblade_rigid: the same
//             shape, rigid.
//   cylinder  circle of radius 5 mm, lowest point (0, gap), axis fixed (no rotation).
//
// The compliant edge (vblade only; rigid tools skip all of this). The width across is cut into
// slices (50 µm); each slice's edge is the tip of an elastic cantilever strip of the cord —
// free length L and thickness t, both config values and assumptions (6.35 mm each: half the
// cord below the clamp) — whose axis runs from the clamp down and back along the V's front face,
// so that it bends along that face's normal b = (−1, 1)/√2 (back and up) and is rigid along its
// axis. A slice's profile is the V translated by u·b, u its tip deflection, with
//   m ü = −k u − c u̇ + F_b,   k = 3 E I / L³ = E Δy t³ / (4 L³),   m = (33/140) ρ Δy t L,
// c = 2ζ√(k m) (ζ = 0.2, rubber's loss, an assumption), F_b the component along b of the forces
// the particles in that slice (by their centre's y) put on the tool: two-way coupled, integrated
// by velocity Verlet in step with the particles. Neighbouring slices are not coupled (no shear
// between them; an assumption that lets one particle deflect its own slice only).
//
// The modulus is NOT scaled like the particles' contact (k_N = 0.34 N/m acts like about 0.1 MPa,
// a million times softer than Ti-6Al-4V): what bends the edge in the scene is the weight,
// inertia and cohesion of the powder, and those are real, unscaled forces; a modulus scaled by
// the particles' factor would let the pile alone bend the edge by about half a millimetre, five
// times the gap. The price: with hard particles replaced by soft ones, a free particle is pushed
// along before the real rubber yields to it, so at 5.5 MPa the edge deflects by far less than a
// micrometre in the scenes. `modulus_scale` (default 1) scales E for studies of that choice.

#include <algorithm>
#include <limits>
#include <string>
#include <vector>

#include <Eigen/Core>

namespace spreadlab::dem {

enum class ToolShape { kBlade45, kBlade90, kVBlade, kVBladeRigid, kCylinder };
std::string ToString(ToolShape shape);
ToolShape ParseToolShape(const std::string& text, const std::string& what);

struct ToolOptions {
  ToolShape shape = ToolShape::kBlade45;
  double gap_m = 100e-6;            // lowest point above the plate (the nominal layer)
  double speed_m_s = 0.05;          // traverse velocity along +x
  double thickness_m = 2e-3;        // blade45, blade90: plate thickness
  double corner_radius_m = 224e-6;  // vblade: radius of the lower corner
  double cord_side_m = 12.7e-3;     // vblade: side of the square cord
  double cylinder_radius_m = 5e-3;  // cylinder
  // The compliant edge (vblade).
  double modulus_pa = 5.5e6;
  double modulus_scale = 1.0;
  double free_length_m = 6.35e-3;
  double strip_thickness_m = 6.35e-3;
  double rubber_density_kg_m3 = 1300.0;
  double slice_width_m = 50e-6;
  double edge_damping_ratio = 0.2;

  bool compliant() const { return shape == ToolShape::kVBlade; }
  void Check() const;  // throws InputError naming the bad field (tool.<key>) and its range
};

// The signed distance to a profile's surface (negative inside), the outward unit normal of the
// nearest surface point in x–z, and the radius of curvature there (0: a flat face or a sharp
// edge, r_eff = r).
struct ProfilePoint {
  double distance = 0;
  double nx = 0, nz = 1;
  double radius_m = 0;
};

// A convex profile: a polygon (counter-clockwise in X–Z) dilated by `round_m` (every corner then
// rounded with that radius), or a circle.
class ToolProfile {
 public:
  explicit ToolProfile(const ToolOptions& options);
  ProfilePoint Distance(double x, double z) const;
  // A cheap lower bound of Distance (the largest distance to the polygon's edge lines, minus
  // the rounding): a point with LowerBound ≥ d has Distance ≥ d.
  double LowerBound(double x, double z) const;
  // A cheaper one still, inline: the distance to the solid's bounding box (below a point with
  // BoxBound ≥ d, LowerBound and Distance are ≥ d too). Most particles are far from the tool,
  // ahead of it or behind, and this rules them out in a few instructions.
  double BoxBound(double x, double z) const {
    return std::max(std::max(box_lo_[0] - x, x - box_hi_[0]),
                    std::max(box_lo_[1] - z, z - box_hi_[1]));
  }
  // The largest X of the solid at heights up to z_top (where the profile's front lies), and the
  // largest −X (how far behind X = 0 it reaches) likewise.
  double FrontExtent(double z_top) const;
  double BackExtent(double z_top) const;

 private:
  std::vector<Eigen::Vector2d> v_;  // polygon vertices (counter-clockwise)
  std::vector<Eigen::Vector2d> n_;  // outward unit normals of edges v_[k] → v_[k+1]
  double round_m_ = 0;
  bool circle_ = false;
  Eigen::Vector2d centre_ = Eigen::Vector2d::Zero();
  double radius_ = 0;
  double box_lo_[2] = {0, 0}, box_hi_[2] = {0, 0};  // of the solid (rounding included), x and z
};

// The tool in the scene: its profile, position and, if compliant, its slices' state.
struct Tool {
  ToolOptions options;
  ToolProfile profile{ToolOptions{}};
  double x_m = 0;  // position of the tool's frame origin along x
  double x_stop_m = std::numeric_limits<double>::infinity();  // withdrawn once x reaches this
  bool active = true;
  // Compliant edge: per slice, deflection along b (m), its rate, and the force along b of the
  // last evaluation (N); empty for a rigid tool.
  double slice_width_m = 0, y0_m = 0;
  std::vector<double> u, u_dot, f_b;
  double k_slice = 0, m_slice = 0, c_slice = 0;
  // The force of the particles on the tool at the last evaluation (N), and its running sum over
  // steps with the number of steps summed (for averages over an interval).
  Eigen::Vector3d force = Eigen::Vector3d::Zero();
  Eigen::Vector3d force_sum = Eigen::Vector3d::Zero();
  long long force_steps = 0;
  double max_deflection_m = 0;  // largest |u| seen

  // `width_y_m` the periodic width the slices tile, from `y0_m`.
  Tool(const ToolOptions& options, double x_start_m, double width_y_m, double y0_m);
  // The bending direction b of the compliant edge (back and up).
  static Eigen::Vector2d BendDirection();
  std::size_t Slice(double y) const;
  // The contact point of a particle at (x, y, z) of radius r: the profile distance in its
  // slice's (deflected) frame.
  ProfilePoint Contact(double x, double y, double z) const;
  // The velocity of the tool's surface in slice s.
  Eigen::Vector3d SurfaceVelocity(std::size_t s) const;
  // Half kick and drift of the slices (velocity Verlet), and the tool's traverse.
  void HalfKick(double dt);
  void Drift(double dt);
  // The stability limit of the edge's own integration (ω dt < 2 with margin): throws InputError
  // if dt is above it.
  void CheckStep(double dt) const;
};

}  // namespace spreadlab::dem
