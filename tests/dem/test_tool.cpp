// Tools: the signed distance of each profile against closed forms, its normal against the
// distance's own gradient, the cheap bound, the start position; the compliant edge's slice as a
// damped oscillator; and a particle larger than the gap met by the rigid and the compliant V.

#include <catch2/catch.hpp>

#include <cmath>
#include <numbers>

#include "dem/engine.h"
#include "dem/size_distribution.h"
#include "dem/tool.h"

using namespace spreadlab;
using dem::ToolShape;

namespace {

dem::ToolOptions Options(ToolShape shape) {
  dem::ToolOptions o;
  o.shape = shape;
  return o;
}

}  // namespace

TEST_CASE("tool profiles give the closed-form distance, normal and edge radius") {
  const double g = 100e-6, s2 = std::sqrt(2.0);
  SECTION("blade90: flat bottom, vertical faces, sharp corners") {
    const dem::ToolProfile p(Options(ToolShape::kBlade90));
    dem::ProfilePoint q = p.Distance(-1e-3, g - 20e-6);  // under the bottom
    CHECK(q.distance == Approx(20e-6).epsilon(1e-12));
    CHECK(q.nz == Approx(-1));
    CHECK(q.radius_m == 0);
    q = p.Distance(30e-6, 0.5e-3);  // in front of the front face
    CHECK(q.distance == Approx(30e-6).epsilon(1e-12));
    CHECK(q.nx == Approx(1));
    q = p.Distance(10e-6, g - 10e-6);  // off the front corner: distance to the corner
    CHECK(q.distance == Approx(10e-6 * s2).epsilon(1e-12));
    CHECK(q.nx == Approx(1 / s2));
    CHECK(q.nz == Approx(-1 / s2));
    CHECK(q.radius_m == 0);
    CHECK(p.Distance(-1e-3, g + 50e-6).distance == Approx(-50e-6).epsilon(1e-12));  // inside
  }
  SECTION("blade45: vertical front, 45° bevel behind a sharp edge") {
    const dem::ToolProfile p(Options(ToolShape::kBlade45));
    const double d = 7e-6;
    // Off the middle of the bevel, along its outward normal (−1, −1)/√2.
    dem::ProfilePoint q = p.Distance(-0.5e-3 - d / s2, g + 0.5e-3 - d / s2);
    CHECK(q.distance == Approx(d).epsilon(1e-9));
    CHECK(q.nx == Approx(-1 / s2));
    CHECK(q.nz == Approx(-1 / s2));
    q = p.Distance(0, g - 30e-6);  // straight under the edge
    CHECK(q.distance == Approx(30e-6).epsilon(1e-12));
    CHECK(q.radius_m == 0);
    CHECK(p.FrontExtent(1e-3) == Approx(0).margin(1e-15));
  }
  SECTION("vblade: 45° faces and a 224 µm rounded corner at the gap") {
    const dem::ToolProfile p(Options(ToolShape::kVBlade));
    const double rc = 224e-6;
    dem::ProfilePoint q = p.Distance(0, g - 15e-6);  // under the corner: on the arc
    CHECK(q.distance == Approx(15e-6).epsilon(1e-9));
    CHECK(q.nz == Approx(-1));
    CHECK(q.radius_m == Approx(rc));
    // Off the front face (outward normal (1, −1)/√2) well above the corner: flat.
    const double t = 2e-3, d = 12e-6;
    const double bx = t + (rc + d) / s2, bz = g + rc + t - (rc + d) / s2;
    q = p.Distance(bx, bz);
    CHECK(q.distance == Approx(d).epsilon(1e-9));
    CHECK(q.nx == Approx(1 / s2));
    CHECK(q.nz == Approx(-1 / s2));
    CHECK(q.radius_m == 0);
  }
  SECTION("cylinder: |p − c| − R") {
    const dem::ToolProfile p(Options(ToolShape::kCylinder));
    const double r = 5e-3;
    const double x = 1.2e-3, z = 0.3e-3;
    const double expect = std::hypot(x, z - (g + r)) - r;
    const dem::ProfilePoint q = p.Distance(x, z);
    CHECK(q.distance == Approx(expect).epsilon(1e-12));
    CHECK(q.radius_m == r);
    CHECK(p.FrontExtent(g + r) == Approx(r));
  }
}

TEST_CASE("tool normals are the gradient of the distance, the bound never exceeds it") {
  for (ToolShape shape :
       {ToolShape::kBlade45, ToolShape::kBlade90, ToolShape::kVBlade, ToolShape::kCylinder}) {
    INFO(dem::ToString(shape));
    const dem::ToolProfile p(Options(shape));
    for (std::uint64_t k = 0; k < 400; ++k) {
      // Points around the lower part of the tool, outside it.
      const double x = -2.5e-3 + 5e-3 * dem::CounterUniform(9, 1, 2 * k);
      const double z = 0.6e-3 * dem::CounterUniform(9, 1, 2 * k + 1);
      const dem::ProfilePoint q = p.Distance(x, z);
      if (q.distance <= 1e-7) continue;
      const double h = 1e-9;
      const double gx = (p.Distance(x + h, z).distance - p.Distance(x - h, z).distance) / (2 * h);
      const double gz = (p.Distance(x, z + h).distance - p.Distance(x, z - h).distance) / (2 * h);
      CHECK(gx == Approx(q.nx).margin(1e-5));
      CHECK(gz == Approx(q.nz).margin(1e-5));
      // Walking back along the normal by the distance lands on the surface.
      CHECK(p.Distance(x - q.distance * q.nx, z - q.distance * q.nz).distance ==
            Approx(0).margin(1e-12));
      CHECK(p.LowerBound(x, z) <= q.distance + 1e-15);
      CHECK(p.BoxBound(x, z) <= q.distance + 1e-15);
    }
  }
  // The box bound is tight where the solid fills its box's face: ahead of the vertical front of
  // the 45° blade, and below the cylinder's lowest point.
  const dem::ToolOptions blade = Options(ToolShape::kBlade45);
  const dem::ToolProfile p45(blade);
  CHECK(p45.BoxBound(1e-3, blade.gap_m + 0.5e-3) == Approx(1e-3).epsilon(1e-12));
  CHECK(p45.Distance(1e-3, blade.gap_m + 0.5e-3).distance == Approx(1e-3).epsilon(1e-12));
  const dem::ToolOptions cyl = Options(ToolShape::kCylinder);
  CHECK(dem::ToolProfile(cyl).BoxBound(0, 0.25 * cyl.gap_m) ==
        Approx(0.75 * cyl.gap_m).epsilon(1e-12));
}

TEST_CASE("a tool's front extent covers the solid below the given height") {
  for (ToolShape shape :
       {ToolShape::kBlade45, ToolShape::kBlade90, ToolShape::kVBlade, ToolShape::kCylinder}) {
    INFO(dem::ToString(shape));
    const dem::ToolProfile p(Options(shape));
    const double z_top = 0.4e-3, front = p.FrontExtent(z_top);
    double seen = -1;
    for (int i = 0; i <= 4000; ++i) {
      for (int j = 0; j <= 200; ++j) {
        const double x = -3e-3 + 6e-3 * i / 4000.0, z = z_top * j / 200.0;
        if (p.Distance(x, z).distance <= 0) seen = std::max(seen, x);
      }
    }
    CHECK(front >= seen - 1e-12);
    CHECK(front <= seen + 224e-6 + 2e-6);  // at most the rounding (and the sampling) over
  }
}

TEST_CASE("a slice of the compliant edge rings down as a damped oscillator") {
  dem::ToolOptions o = Options(ToolShape::kVBlade);
  dem::Tool tool(o, 0.0, 1e-3, 0.0);
  REQUIRE(tool.u.size() == 20);  // 1 mm in 50 µm slices
  const double k = tool.k_slice, m = tool.m_slice;
  // The tip stiffness of a cantilever strip (3EI/L³, I = Δy t³/12) and its Rayleigh mass.
  CHECK(k == Approx(3 * 5.5e6 * (50e-6 * std::pow(6.35e-3, 3) / 12) / std::pow(6.35e-3, 3)));
  CHECK(m == Approx(33.0 / 140 * 1300 * 50e-6 * 6.35e-3 * 6.35e-3));
  tool.active = false;  // at rest along x; only the slices move
  const double omega = std::sqrt(k / m), zeta = o.edge_damping_ratio;
  const double wd = omega * std::sqrt(1 - zeta * zeta);
  const double dt = 0.002 / omega, u0 = 1e-6;
  tool.u[3] = u0;
  double t = 0, worst = 0;
  for (int s = 0; s < 5000; ++s) {
    tool.HalfKick(dt);
    for (std::size_t q = 0; q < tool.u.size(); ++q) tool.u[q] += dt * tool.u_dot[q];
    tool.HalfKick(dt);
    t += dt;
    const double exact = u0 * std::exp(-zeta * omega * t) *
                         (std::cos(wd * t) + zeta / std::sqrt(1 - zeta * zeta) * std::sin(wd * t));
    worst = std::max(worst, std::abs(tool.u[3] - exact));
  }
  CHECK(worst < 2e-3 * u0);
  CHECK(tool.u[2] == 0.0);  // slices are not coupled
  CHECK_NOTHROW(tool.CheckStep(1.24e-6));
  CHECK_THROWS_WITH(tool.CheckStep(1.0 / omega), Catch::Contains("time step below"));
}

namespace {

// One particle of 150 µm diameter at rest on the plate, the V (rigid or compliant) coming from
// behind with its corner 100 µm above the plate; returns the particle's final x (NaN if it was
// pushed past the sink) and the tool's final x and largest deflection.
struct BigParticleRun {
  double particle_x, tool_x, max_deflection;
};
BigParticleRun MeetBigParticle(ToolShape shape, double modulus_scale) {
  dem::DemOptions o;
  // μ = 0.2: at the default 0.4, close to the wedging limit of a 45° face on a plate
  // (tan 22.5° = 0.414, and the dashpot adds to the normal force the Coulomb cap uses), the
  // rigid V wedges the particle and the soft contacts let it be squeezed through beneath it
  // (peak force 7.5 µN against 2.7 µN for the compliant edge, which lifts by 133 µm instead).
  o.friction = 0.2;
  dem::Particles p;
  const double r = 75e-6;
  p.Add(dem::Vec3(1e-3, 0.15e-3, r), dem::Vec3::Zero(), r, o.density_kg_m3);
  dem::Box box;
  box.lo = dem::Vec3(-1e-3, 0, 0);
  box.hi = dem::Vec3(8e-3, 0.3e-3, 1e-3);
  box.periodic = {false, true, false};
  dem::Engine e(o, box, {{dem::Vec3(0, 0, 1), 0.0, dem::Vec3::Zero()}}, std::move(p));
  e.Run(2000);  // at rest on the plate
  dem::ToolOptions t = Options(shape);
  t.modulus_scale = modulus_scale;
  dem::Tool tool(t, 0.3e-3, 0.3e-3, 0.0);
  tool.x_stop_m = 6e-3;
  e.SetTool(tool);
  e.SetSink(7e-3);
  while (e.tool()->active) e.Run(1000);
  e.Run(20000);
  BigParticleRun out;
  out.particle_x = e.particles().size() ? e.particles().x[0].x() : std::nan("");
  out.tool_x = e.tool()->x_m;
  out.max_deflection = e.tool()->max_deflection_m;
  return out;
}

}  // namespace

TEST_CASE("a particle larger than the gap: the rigid V pushes it along, the compliant V passes") {
  // The compliant edge here has its modulus scaled by the particles' own factor (1e-6: k_N
  // acts like 0.1 MPa against Ti-6Al-4V's 110 GPa), so the edge yields before the particle
  // slides; at the real modulus a free particle is pushed along by both (dem/tool.h).
  const BigParticleRun rigid = MeetBigParticle(ToolShape::kVBladeRigid, 1.0);
  const BigParticleRun soft = MeetBigParticle(ToolShape::kVBlade, 1e-6);
  INFO("rigid: particle at " << rigid.particle_x << " m; compliant: particle at " << soft.particle_x
                             << " m, deflection " << soft.max_deflection << " m, tool at "
                             << soft.tool_x << " m");
  // Rigid: carried ahead of the tool all the way (past where it was withdrawn).
  CHECK(!(rigid.particle_x < rigid.tool_x));
  // Compliant: the edge lifted by more than the particle stands above the gap (u·b_z ≥ 50 µm)
  // and left the particle behind it, on the build area.
  CHECK(soft.max_deflection / std::sqrt(2.0) > 50e-6);
  REQUIRE(std::isfinite(soft.particle_x));
  CHECK(soft.particle_x < soft.tool_x);
  CHECK(soft.particle_x < 6e-3);
}
