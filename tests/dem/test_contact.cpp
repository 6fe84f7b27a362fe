// The contact law, part by part, against closed forms.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstring>
#include <numbers>
#include <random>

#include "dem/contact/adhesion.h"
#include "dem/contact/batch.h"
#include "dem/contact/normal.h"
#include "dem/contact/tangential.h"

using namespace spreadlab::dem::contact;

namespace {

constexpr double kPi = std::numbers::pi;
constexpr double kDensity = 4430.0;  // Ti-6Al-4V, kg/m³
constexpr double kStiffness = 0.34;  // N/m

double Mass(double r) { return 4.0 / 3.0 * kPi * r * r * r * kDensity; }

// The clipped collision integrated as an ODE with classical RK4 at a tiny step: the reference
// for the closed form. State (δ, δ̇); contact ends when the force k δ + d δ̇ reaches zero.
ClippedCollision Rk4(double k, double d, double m, double steps_per_t0) {
  const double t0 = std::sqrt(m / k);
  const double h = t0 / steps_per_t0;
  double x = 0, v = 1.0, t = 0;
  auto acc = [&](double xx, double vv) { return -(k * xx + d * vv) / m; };
  for (;;) {
    const double k1x = v, k1v = acc(x, v);
    const double k2x = v + 0.5 * h * k1v, k2v = acc(x + 0.5 * h * k1x, v + 0.5 * h * k1v);
    const double k3x = v + 0.5 * h * k2v, k3v = acc(x + 0.5 * h * k2x, v + 0.5 * h * k2v);
    const double k4x = v + h * k3v, k4v = acc(x + h * k3x, v + h * k3v);
    const double xn = x + h / 6 * (k1x + 2 * k2x + 2 * k3x + k4x);
    const double vn = v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v);
    const double f_old = k * x + d * v, f_new = k * xn + d * vn;
    if (t > 0 && f_new <= 0) {
      // Linear interpolation to the force zero inside the step.
      const double a = f_old / (f_old - f_new);
      ClippedCollision c;
      c.duration_s = t + a * h;
      c.restitution = -(v + a * (vn - v));
      c.valid = true;
      return c;
    }
    x = xn;
    v = vn;
    t += h;
  }
}

}  // namespace

TEST_CASE("the source's damping realises e exactly when the force is not clipped") {
  const double m = ReducedMass(Mass(15e-6), Mass(15e-6));
  for (double e : {0.1, 0.4, 0.9}) {
    const double d = DampingFromRestitution(e, kStiffness, m);
    const double beta = d / (2 * m), w = std::sqrt(kStiffness / m - beta * beta);
    // The overlap returns to zero at t = π/ω with speed v e^{−βπ/ω}.
    CHECK(std::exp(-beta * kPi / w) == Approx(e).epsilon(1e-12));
  }
}

TEST_CASE("clipped linear dashpot: closed form against a converged ODE solve") {
  const double m = ReducedMass(Mass(15e-6), Mass(15e-6));
  for (double e : {0.1, 0.4, 0.9}) {
    const double d = DampingFromRestitution(e, kStiffness, m);
    const ClippedCollision c = ClippedLinearDashpot(kStiffness, d, m);
    const ClippedCollision ode = Rk4(kStiffness, d, m, 2e5);
    INFO("e " << e << ": realised " << c.restitution << ", duration " << c.duration_s);
    REQUIRE(c.valid);
    CHECK(c.restitution == Approx(ode.restitution).epsilon(1e-6));
    CHECK(c.duration_s == Approx(ode.duration_s).epsilon(1e-6));
    CHECK(c.restitution > e);  // the clip ends the contact early
  }
  // The figures DESIGN.md quotes: about 0.472 for e = 0.4 and 0.253 for e = 0.1.
  CHECK(
      ClippedLinearDashpot(kStiffness, DampingFromRestitution(0.4, kStiffness, m), m).restitution ==
      Approx(0.472).margin(0.001));
  CHECK(
      ClippedLinearDashpot(kStiffness, DampingFromRestitution(0.1, kStiffness, m), m).restitution ==
      Approx(0.253).margin(0.001));
  // Over-damped contacts have a closed form too.
  const double d_over = 3.0 * std::sqrt(kStiffness * m);
  const ClippedCollision over = ClippedLinearDashpot(kStiffness, d_over, m);
  REQUIRE(over.valid);
  CHECK(over.restitution == Approx(Rk4(kStiffness, d_over, m, 2e5).restitution).epsilon(1e-5));
}

TEST_CASE("the damping option that realises the configured restitution does so") {
  const double m = ReducedMass(Mass(12e-6), Mass(20e-6));
  for (double e : {0.05, 0.1, 0.4, 0.9, 0.99}) {
    const double d = DampingForRealisedRestitution(e, kStiffness, m);
    CHECK(ClippedLinearDashpot(kStiffness, d, m).restitution == Approx(e).epsilon(1e-9));
    CHECK(d > DampingFromRestitution(e, kStiffness, m));  // more damping than the source's formula
  }
  CHECK(DampingForRealisedRestitution(1.0, kStiffness, m) == 0.0);
}

TEST_CASE("a head-on collision integrated by velocity Verlet matches the closed form") {
  // Two Ti-6Al-4V spheres of 15 µm radius at 0.1 m/s closing speed; dt ≈ contact time / 500.
  const double r = 15e-6, mi = Mass(r), m = ReducedMass(mi, mi);
  for (double e : {0.1, 0.4, 0.9}) {
    const double d = DampingFromRestitution(e, kStiffness, m);
    const ClippedCollision exact = ClippedLinearDashpot(kStiffness, d, m);
    const double dt = exact.duration_s / 500;
    double x1 = -r - 1e-8, x2 = r + 1e-8, v1 = 0.05, v2 = -0.05, t_contact = 0;
    auto force = [&](double a, double b, double va, double vb) {  // on particle 2, +x
      return NormalForce(2 * r - (b - a), va - vb, kStiffness, d);
    };
    double f = force(x1, x2, v1, v2);
    for (int step = 0; step < 100000; ++step) {
      // Velocity Verlet; the dashpot sees the half-step velocities.
      const double h1 = v1 - 0.5 * dt * f / mi, h2 = v2 + 0.5 * dt * f / mi;
      x1 += h1 * dt;
      x2 += h2 * dt;
      f = force(x1, x2, h1, h2);
      v1 = h1 - 0.5 * dt * f / mi;
      v2 = h2 + 0.5 * dt * f / mi;
      if (f > 0) t_contact += dt;
      if (x2 - x1 > 2 * r + 1e-8 && v2 - v1 > 0) break;
    }
    const double realised = (v2 - v1) / 0.1;
    INFO("e " << e << ": realised " << realised << " vs " << exact.restitution);
    CHECK(realised == Approx(exact.restitution).epsilon(0.005));
    CHECK(t_contact == Approx(exact.duration_s).epsilon(0.01));
  }
}

TEST_CASE("the time step scale of the Ti-6Al-4V distribution is 7.5 microseconds") {
  const double t0 = std::sqrt(Mass(10.1117e-6) / kStiffness);
  CHECK(t0 == Approx(7.5e-6).margin(0.05e-6));
}

TEST_CASE("DMT adhesion: pull-off force, join gap, continuity, cut-off") {
  const double A = 4e-19, cutoff = 1e-6, r = ReducedRadius(13.5e-6, 13.5e-6);
  for (double gamma_mj : {0.02, 0.04, 0.08, 0.16, 0.32, 0.64, 1.28}) {
    const double gamma = gamma_mj * 1e-3;
    const double f_po = PullOffForce(gamma, r);
    CHECK(f_po == Approx(4 * kPi * gamma * r).epsilon(1e-15));
    const double g0 = AdhesionJoinGap(A, gamma);
    CHECK(g0 == Approx(std::sqrt(A * r / (6 * f_po))).epsilon(1e-12));
    CHECK(AdhesionForce(-1e-7, r, gamma, A, cutoff) == f_po);  // in contact
    CHECK(AdhesionForce(g0, r, gamma, A, cutoff) == f_po);
    CHECK(AdhesionForce(g0 * (1 + 1e-9), r, gamma, A, cutoff) == Approx(f_po).epsilon(1e-8));
    CHECK(AdhesionForce(2 * g0, r, gamma, A, cutoff) == Approx(f_po / 4).epsilon(1e-12));
    CHECK(AdhesionForce(cutoff * 1.0001, r, gamma, A, cutoff) == 0.0);
  }
  CHECK(AdhesionJoinGap(A, 0.02e-3) == Approx(16.3e-9).margin(0.1e-9));   // DESIGN: 16 nm
  CHECK(AdhesionJoinGap(A, 1.28e-3) == Approx(2.04e-9).margin(0.02e-9));  // DESIGN: 2 nm
  CHECK(AdhesionForce(0.0, r, 0.0, A, cutoff) == 0.0);                    // γ = 0: none
  CHECK(ReducedRadius(13.5e-6, INFINITY) == 13.5e-6);                     // a wall
}

TEST_CASE("tangential spring: sticks below the Coulomb cap, slides at it with the history reset") {
  const Vec3 n(0, 0, 1);
  SpringDashpotCap p{0.34 * TangentialStiffnessRatio(0.342), 1e-7, 0.4};
  CHECK(TangentialStiffnessRatio(0.342) == Approx(0.658 / 0.829));
  Vec3 spring = Vec3::Zero();
  const Vec3 v(1e-3, 0, 0);
  const double dt = 1e-6, f_n = 1e-5;
  // Stick: the force is the spring plus the dashpot.
  CappedForce f = CappedSpringDashpot(spring, n, v, dt, p, f_n);
  CHECK(!f.capped);
  CHECK(f.force.x() == Approx(-p.stiffness * 1e-9 - p.damping * 1e-3));
  // Keep pushing: the force reaches μ F_N and stays there, the spring at the Coulomb limit.
  for (int i = 0; i < 100000; ++i) f = CappedSpringDashpot(spring, n, v, dt, p, f_n);
  CHECK(f.capped);
  CHECK(f.force.norm() == Approx(0.4 * f_n).epsilon(1e-12));
  CHECK((-p.stiffness * spring).isApprox(f.force, 1e-12));
  // The history follows the contact plane as it turns, keeping its length.
  Vec3 h(3e-9, 0, 1e-9);
  const double len = h.norm();
  RotateIntoTangentPlane(h, n);
  CHECK(h.z() == Approx(0).margin(1e-24));
  CHECK(h.norm() == Approx(len).epsilon(1e-12));
  // No normal force, no friction.
  Vec3 s2 = Vec3(1e-9, 0, 0);
  CHECK(CappedSpringDashpot(s2, n, v, dt, p, 0.0).force.norm() == 0.0);
}

TEST_CASE("rolling resistance: kinematics, dissipation and the torque cap") {
  const double r = 13.5e-6;
  // A sphere rolling along +x on a plane below it: ω along +y, n (sphere → plane) = −z; its
  // rolling velocity r (ω × n) is −ω r x̂, the velocity of its lowest point relative to its centre.
  const Vec3 down(0, 0, -1);
  const Vec3 w(0, 2.0, 0);
  const Vec3 vr = RollingVelocity(w, Vec3::Zero(), r, down);
  CHECK(vr.isApprox(Vec3(-2.0 * r, 0, 0), 1e-12));
  // The dashpot alone always takes energy: torque · ω < 0.
  SpringDashpotCap p{0.0, 1e-6, 0.07};
  Vec3 hist = Vec3::Zero();
  const CappedForce f = CappedSpringDashpot(hist, down, vr, 1e-6, p, 1.0);
  CHECK(RollingTorque(f.force, r, down).dot(w) < 0);
  // Beyond the cap, the torque is μ_R r_eff F_N exactly.
  SpringDashpotCap stiff{10.0, 1e-3, 0.07};
  Vec3 h2 = Vec3::Zero();
  const double f_n = 2e-9;
  const CappedForce c = CappedSpringDashpot(h2, down, vr, 1e-6, stiff, f_n);
  CHECK(c.capped);
  CHECK(RollingTorque(c.force, r, down).norm() == Approx(0.07 * r * f_n).epsilon(1e-12));
  CHECK(RollingTorque(c.force, r, down).dot(w) < 0);  // it opposes the rolling
}

namespace {

// A batch of random contacts of the Ti-6Al-4V scale: touching, sliding and sticking, in the
// adhesion range and beyond it, walls among them.
Batch RandomBatch(std::uint64_t seed) {
  std::mt19937_64 g(seed);
  std::uniform_real_distribution<double> u(-1, 1);
  Batch b;
  b.count = Batch::kSize;
  for (int l = 0; l < b.count; ++l) {
    const bool wall = l % 5 == 0;
    const double ri = 15e-6 * (1 + 0.3 * u(g)), rj = wall ? 0.0 : 15e-6 * (1 + 0.3 * u(g));
    const double gap = 1e-9 * (l % 3 == 0 ? 2e3 * (1 + u(g)) : 5 * u(g));  // some apart
    Eigen::Vector3d n(u(g), u(g), u(g));
    n.normalize();
    if (wall) {
      b.dx[l] = n.x(), b.dy[l] = n.y(), b.dz[l] = n.z(), b.dist2[l] = 1, b.rsum[l] = 1;
      b.gap_add[l] = gap;
    } else {
      const double dist = ri + rj + gap;
      b.dx[l] = dist * n.x(), b.dy[l] = dist * n.y(), b.dz[l] = dist * n.z();
      b.dist2[l] = b.dx[l] * b.dx[l] + b.dy[l] * b.dy[l] + b.dz[l] * b.dz[l];
      b.rsum[l] = ri + rj, b.gap_add[l] = 0;
    }
    b.ri[l] = ri, b.rj[l] = rj;
    b.reff[l] = wall ? ri : ri * rj / (ri + rj);
    const double mi = Mass(ri), mj = wall ? 0 : Mass(rj);
    b.sqm[l] = std::sqrt(wall ? mi : mi * mj / (mi + mj));
    // Odd lanes slow (sticking), even lanes fast (sliding); every fourth a fresh contact.
    const double vs = l % 2 ? 1e-6 : 0.02, ws = l % 2 ? 0.05 : 1e3;
    b.vx[l] = vs * u(g), b.vy[l] = vs * u(g), b.vz[l] = vs * u(g);
    b.wix[l] = ws * u(g), b.wiy[l] = ws * u(g), b.wiz[l] = ws * u(g);
    b.wjx[l] = wall ? 0 : ws * u(g), b.wjy[l] = wall ? 0 : ws * u(g);
    b.wjz[l] = wall ? 0 : ws * u(g);
    const double h = l % 4 == 0 ? 0 : (l % 2 ? 1e-13 : 1e-7);
    b.htx[l] = h * u(g), b.hty[l] = h * u(g), b.htz[l] = h * u(g);
    b.hrx[l] = h * u(g), b.hry[l] = h * u(g), b.hrz[l] = h * u(g);
  }
  return b;
}

BatchLaw Law(double gamma) {
  const double k_t = kStiffness * TangentialStiffnessRatio(0.342), zeta = 0.28;
  return {.k_n = kStiffness,
          .k_t = k_t,
          .k_r = k_t,
          .dt = 1.24e-6,
          .damp_n = 2 * zeta * std::sqrt(kStiffness),
          .damp_t = 2 * zeta * std::sqrt(k_t),
          .damp_r = 2 * zeta * std::sqrt(k_t),
          .friction = 0.4,
          .rolling_friction = 0.07,
          .pull_off_per_r = PullOffForce(gamma, 1.0),
          .join_gap = gamma > 0 ? AdhesionJoinGap(4e-19, gamma) : 0.0,
          .hamaker_over_6 = 4e-19 / 6,
          .cutoff = 1e-6};
}

}  // namespace

TEST_CASE("the contact batch is the composition of the stateless parts, contact by contact") {
  using V = Eigen::Vector3d;
  for (double gamma : {0.0, 0.32e-3}) {
    const BatchLaw law = Law(gamma);
    const Batch in = RandomBatch(7);
    Batch out = in;
    Evaluate(BestBatchIsa(), gamma > 0, true, law, out);
    int touching = 0, sliding = 0, attracting = 0;
    for (int l = 0; l < in.count; ++l) {
      // The same contact from normal.h, tangential.h and adhesion.h.
      const V d(in.dx[l], in.dy[l], in.dz[l]);
      const double dist = std::sqrt(in.dist2[l]);
      const V n = d / dist;
      const double gap = dist - in.rsum[l] + in.gap_add[l];
      const V v(in.vx[l], in.vy[l], in.vz[l]), wi(in.wix[l], in.wiy[l], in.wiz[l]),
          wj(in.wjx[l], in.wjy[l], in.wjz[l]);
      V ht(in.htx[l], in.hty[l], in.htz[l]), hr(in.hrx[l], in.hry[l], in.hrz[l]);
      V f = AdhesionForce(gap, in.reff[l], gamma, 4e-19, 1e-6) * n, ti = V::Zero(), tj = ti;
      attracting += gamma > 0 && gap >= 0 && gap < 1e-6;
      if (gap < 0) {
        ++touching;
        const double fn = NormalForce(-gap, v.dot(n), law.k_n, law.damp_n * in.sqm[l]);
        f -= fn * n;
        const V vt = TangentialVelocity(v, V::Zero(), wi, wj, in.ri[l], in.rj[l], n);
        const CappedForce ft = CappedSpringDashpot(
            ht, n, vt, law.dt, {law.k_t, law.damp_t * in.sqm[l], law.friction}, fn);
        sliding += ft.capped;
        f += ft.force;
        ti += in.ri[l] * n.cross(ft.force);
        tj += in.rj[l] * n.cross(ft.force);
        const CappedForce fr =
            CappedSpringDashpot(hr, n, RollingVelocity(wi, wj, in.reff[l], n), law.dt,
                                {law.k_r, law.damp_r * in.sqm[l], law.rolling_friction}, fn);
        ti += RollingTorque(fr.force, in.reff[l], n);
        tj -= RollingTorque(fr.force, in.reff[l], n);
      } else {
        ht.setZero();
        hr.setZero();
      }
      auto same = [](const V& a, double x, double y, double z) {
        const double scale = std::max(a.norm(), 1e-30);
        return (a - V(x, y, z)).norm() <= 1e-9 * scale;
      };
      INFO("contact " << l << ", gap " << gap);
      CHECK(same(f, out.fx[l], out.fy[l], out.fz[l]));
      CHECK(same(ti, out.tix[l], out.tiy[l], out.tiz[l]));
      CHECK(same(tj, out.tjx[l], out.tjy[l], out.tjz[l]));
      CHECK(same(ht, out.htx[l], out.hty[l], out.htz[l]));
      CHECK(same(hr, out.hrx[l], out.hry[l], out.hrz[l]));
      CHECK(out.touching[l] == (gap < 0 ? 1.0 : 0.0));
    }
    INFO("touching " << touching << ", sliding " << sliding << ", attracting " << attracting);
    // The batch covers every branch of the law.
    CHECK(touching > 10);
    CHECK(sliding > 3);
    CHECK(touching - sliding > 3);
    if (gamma > 0) CHECK(attracting > 3);
  }
}

TEST_CASE("every instruction-set variant of the contact batch gives the same bits") {
  const Batch in = RandomBatch(11);
  Batch ref = in;
  Evaluate(BatchIsa::kBase, true, true, Law(0.32e-3), ref);
  int variants = 0;
  for (BatchIsa isa : {BatchIsa::kV3, BatchIsa::kV4}) {
    if (!BatchIsaAvailable(isa)) continue;
    ++variants;
    for (bool adhesion : {false, true}) {
      for (bool rolling : {false, true}) {
        Batch a = in, b = in;
        Evaluate(BatchIsa::kBase, adhesion, rolling, Law(0.32e-3), a);
        Evaluate(isa, adhesion, rolling, Law(0.32e-3), b);
        INFO(BatchIsaName(isa) << ", adhesion " << adhesion << ", rolling " << rolling);
        CHECK(std::memcmp(&a, &b, sizeof a) == 0);
      }
    }
  }
  WARN("instruction-set variants compared with the base one: " << variants);
}
