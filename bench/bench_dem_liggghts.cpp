// The spreadlab side of the side-by-side DEM speed benchmark against LIGGGHTS 3.8
// (bench/bench_liggghts.sh drives it). It exports one bed to both codes, runs spreadlab on it,
// and measures a LIGGGHTS result with the same function as ours, so the only thing compared
// is the codes, not how each was set up or measured. Usage:
//   bench_dem_liggghts export --particles N --out DIR [--settled] [--max-steps K]
//     the `settle` scene of N particles (bench_dem's geometry), optionally settled; writes
//     DIR/bed.h5 (spreadlab restart), DIR/bed.data (LIGGGHTS `atom_style granular` data file)
//     and DIR/params.txt (shell-sourceable numbers for bench/liggghts/bed.in).
//     --max-steps caps the settle (0: until settled, as bench_dem) — for trying the tool cheaply.
//   bench_dem_liggghts run --bed DIR --steps S --threads T [--gamma G_J_m2]
//     S steps of DIR/bed.h5, timed; prints one line: particle-steps/s, packing, contacts.
//   bench_dem_liggghts packing --dump FILE --bed DIR
//     the packing fraction and contacts of the last snapshot of a LIGGGHTS `dump custom` file
//     (columns id x y z radius), with the particles of DIR checked by id and radius.
// The spreading scene (bench/bench_liggghts_spread.sh, blade45 or blade90 only):
//   bench_dem_liggghts spread-export --scene FILE --out DIR [--gamma G_mJ_m2]
//     the scene's settled pile: DIR/bed.h5 (spreadlab bed), DIR/bed.data, DIR/blade.stl (the
//     tool's profile at its start, across the width) and DIR/params.txt (for spread.in).
//   bench_dem_liggghts spread-run --scene FILE --bed DIR --threads T [--gamma G] [--no-freeze]
//     spreadlab's spread of DIR/bed.h5, timed; one line: wall time, steps, layer.
//   bench_dem_liggghts spread-layer --scene FILE --dump FILE
//     the layer of a LIGGGHTS final dump through our own projection and statistics.
// Output lines are `<code> key=value ...`; errors are one message on stderr and exit 1 (2 for
// usage).

#include <omp.h>

#include <algorithm>
#include <array>
#include <charconv>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <initializer_list>
#include <map>
#include <numbers>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include "dem/contact/tangential.h"
#include "dem/engine.h"
#include "dem/options.h"
#include "dem/scene.h"
#include "dem/size_distribution.h"
#include "dem/spread.h"
#include "layer/error.h"
#include "layer/moments.h"
#include "pipeline/scene_config.h"

using namespace spreadlab;
namespace fs = std::filesystem;

namespace {

constexpr const char* kUsage =
    "usage: bench_dem_liggghts export --particles N --out DIR [--settled] [--max-steps K]\n"
    "       bench_dem_liggghts run --bed DIR --steps S --threads T [--gamma G_J_m2]\n"
    "       bench_dem_liggghts packing --dump FILE --bed DIR\n"
    "       bench_dem_liggghts spread-export --scene FILE --out DIR [--gamma G_mJ_m2]\n"
    "       bench_dem_liggghts spread-run --scene FILE --bed DIR --threads T [--gamma G]"
    " [--no-freeze]\n"
    "       bench_dem_liggghts spread-layer --scene FILE --dump FILE\n";

// A command-line mistake: reported with the usage text and exit code 2.
class UsageError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// `--name value` pairs and bare `--flag`s of one subcommand. Only the names the subcommand
// declares are accepted, so a typo is an error instead of a silently ignored option.
class Flags {
 public:
  Flags(int argc, char** argv, const std::vector<std::string>& valued,
        const std::vector<std::string>& bare) {
    for (int a = 2; a < argc; ++a) {
      const std::string name = argv[a];
      if (std::find(bare.begin(), bare.end(), name) != bare.end()) {
        values_[name] = "";
      } else if (std::find(valued.begin(), valued.end(), name) != valued.end()) {
        if (a + 1 >= argc) throw UsageError(name + " needs a value");
        values_[name] = argv[++a];
      } else {
        throw UsageError("unknown option '" + name + "'");
      }
    }
  }
  bool Has(const std::string& name) const { return values_.count(name) > 0; }
  std::string String(const std::string& name) const {
    if (!Has(name)) throw UsageError(name + " is required");
    return values_.at(name);
  }
  std::int64_t Int(const std::string& name, std::int64_t fallback, std::int64_t lo,
                   std::int64_t hi) const {
    if (!Has(name)) return fallback;
    const std::string& s = values_.at(name);
    std::int64_t v = 0;
    const auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
    if (ec != std::errc() || end != s.data() + s.size() || v < lo || v > hi) {
      throw UsageError(name + " must be an integer in [" + std::to_string(lo) + ", " +
                       std::to_string(hi) + "], not '" + s + "'");
    }
    return v;
  }
  double Double(const std::string& name, double fallback, double lo, double hi) const {
    if (!Has(name)) return fallback;
    const std::string& s = values_.at(name);
    std::size_t used = 0;
    double v = 0;
    try {
      v = std::stod(s, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (used != s.size() || !(v >= lo && v <= hi)) {
      char buf[128];
      std::snprintf(buf, sizeof buf, " must be a number in [%g, %g], not '", lo, hi);
      throw UsageError(name + buf + s + "'");
    }
    return v;
  }

 private:
  std::map<std::string, std::string> values_;
};

// bench_dem's bed: a strip 1 mm across x and at least 0.3 mm along y, widened with N so that
// every size gives a layer about four particles deep.
dem::SceneOptions SettleScene(std::int64_t particles) {
  dem::SceneOptions s = dem::FlatBedScene(particles);  // bench_dem's beds
  s.ke_per_particle_j = 1e-15;
  return s;
}

double MedianRadius(const dem::Particles& p) {
  std::vector<double> r = p.r;
  const auto mid = r.begin() + static_cast<std::ptrdiff_t>(r.size() / 2);
  std::nth_element(r.begin(), mid, r.end());
  return *mid;
}

// The numbers LIGGGHTS needs to run the same law as DemOptions (SI units).
struct LiggghtsParams {
  double dt_s = 0, kn_n_m = 0, kt_n_m = 0;
  double gamman_per_s = 0, gammat_per_s = 0;  // damping per unit effective mass, 1/s
  double friction = 0, rolling_friction = 0;
  double skin_m = 0, density_kg_m3 = 0, gravity_m_s2 = 0;
  double cohesion_energy_density_j_m3 = 0;  // SJKR; see CohesionEnergyDensity
  double median_radius_m = 0;               // the pair the dashpots match
};

// SJKR adds −c·A to the normal force, A the contact area, ≈ π·2r_eff·δ for a small overlap δ: it
// softens the linear spring by 2π c r_eff and cannot pull two particles apart from touching, so
// it has no pull-off force and no value of c reproduces our DMT adhesion (γ enters nowhere).
// Above c = k_N / (2π r_eff) the net contact force turns attractive and grows with the overlap,
// and the pair collapses. We take half of that limit for the stiffest case, a wall contact of
// the largest allowed particle (r_eff = r_max): every contact then keeps at least half of its
// stiffness (a median pair loses ~8 %). The benchmark compares speed; the kernel costs the same
// at any c.
double CohesionEnergyDensity(const dem::DemOptions& o) {
  return 0.5 * o.stiffness_n_m / (2.0 * std::numbers::pi * dem::SizeDistribution{}.max_m);
}

LiggghtsParams ParamsFor(const dem::Engine& e) {
  const dem::DemOptions& o = e.options();
  LiggghtsParams q;
  q.dt_s = e.time_step().dt_s;
  q.kn_n_m = o.stiffness_n_m;
  q.kt_n_m = o.stiffness_n_m * dem::contact::TangentialStiffnessRatio(o.poisson);
  // Our dashpot is d = 2ζ√(k m_eff); hooke/stiffness with absolute_damping off applies
  // m_eff·gamma, so gamma = d / m_eff = 2ζ√(k / m_eff). That is exact for one m_eff only —
  // we take two particles of the bed's median radius; a pair of mass ratio s to it gets ζ·√s in
  // LIGGGHTS (over-damped for the largest particles). Good enough for a speed comparison, not
  // for comparing dynamics.
  q.median_radius_m = MedianRadius(e.particles());
  const double m_median =
      4.0 / 3.0 * std::numbers::pi * std::pow(q.median_radius_m, 3) * o.density_kg_m3;
  const double m_eff = 0.5 * m_median;
  const double zeta = dem::DampingRatio(o);
  q.gamman_per_s = 2.0 * zeta * std::sqrt(q.kn_n_m / m_eff);
  q.gammat_per_s = o.tangential_damping ? 2.0 * zeta * std::sqrt(q.kt_n_m / m_eff) : 0.0;
  q.friction = o.friction;
  q.rolling_friction = o.rolling_friction;
  q.skin_m = o.skin_m;  // read at run time: the default may change
  q.density_kg_m3 = o.density_kg_m3;
  if (o.gravity.x() != 0 || o.gravity.y() != 0 || !(o.gravity.z() < 0)) {
    throw InputError("the LIGGGHTS input expects gravity along −z; DemOptions has another");
  }
  q.gravity_m_s2 = -o.gravity.z();
  q.cohesion_energy_density_j_m3 = CohesionEnergyDensity(o);
  return q;
}

std::ofstream OpenForWrite(const fs::path& path) {
  std::ofstream out(path);
  if (!out) throw InputError("cannot write '" + path.string() + "'");
  return out;
}

void CloseChecked(std::ofstream& out, const fs::path& path) {
  out.close();
  if (!out) throw InputError("writing '" + path.string() + "' failed (disk full?)");
}

// A LAMMPS data file for `atom_style granular` (atom: id type diameter density x y z; velocity:
// id vx vy vz ωx ωy ωz). Ids are ours + 1 (LAMMPS ids start at 1), so a dump maps back by id
// whatever order either code keeps its particles in. %.17g makes the values round-trip exactly:
// both codes start from the same positions and radii (2r is exact in binary).
// The box is the engine's unless `lo`, `hi` are given.
void WriteDataFile(const dem::Engine& e, const fs::path& path,
                   std::optional<std::pair<dem::Vec3, dem::Vec3>> extent = std::nullopt) {
  const dem::Particles& p = e.particles();
  dem::Box box = e.box();
  if (extent) {
    box.lo = extent->first;
    box.hi = extent->second;
  } else if (!(box.periodic[0] && box.periodic[1] && !box.periodic[2] && box.lo.z() == 0.0)) {
    throw InputError("the bed must be periodic in x and y with the plate at z = 0");
  }
  std::ofstream out = OpenForWrite(path);
  char line[512];
  out << "spreadlab settle bed for LIGGGHTS (bench_dem_liggghts export), SI units\n\n";
  out << p.size() << " atoms\n1 atom types\n\n";
  for (int a = 0; a < 3; ++a) {
    std::snprintf(line, sizeof line, "%.17g %.17g %clo %chi\n", box.lo[a], box.hi[a], "xyz"[a],
                  "xyz"[a]);
    out << line;
  }
  out << "\nAtoms\n\n";
  const double density = e.options().density_kg_m3;
  for (std::size_t i = 0; i < p.size(); ++i) {
    std::snprintf(line, sizeof line, "%lld 1 %.17g %.17g %.17g %.17g %.17g\n",
                  static_cast<long long>(p.id[i] + 1), 2.0 * p.r[i], density, p.x[i].x(),
                  p.x[i].y(), p.x[i].z());
    out << line;
  }
  out << "\nVelocities\n\n";
  for (std::size_t i = 0; i < p.size(); ++i) {
    std::snprintf(line, sizeof line, "%lld %.17g %.17g %.17g %.17g %.17g %.17g\n",
                  static_cast<long long>(p.id[i] + 1), p.v[i].x(), p.v[i].y(), p.v[i].z(),
                  p.w[i].x(), p.w[i].y(), p.w[i].z());
    out << line;
  }
  CloseChecked(out, path);
}

void WriteParams(const dem::Engine& e, const LiggghtsParams& q, std::int64_t settle_steps,
                 const fs::path& path) {
  const dem::Box& box = e.box();
  std::ofstream out = OpenForWrite(path);
  char line[256];
  auto put = [&](const char* name, double v) {
    std::snprintf(line, sizeof line, "%s=%.17g\n", name, v);
    out << line;
  };
  out << "# LIGGGHTS parameters for this bed from spreadlab's DemOptions{} (SI units):\n"
         "# written by bench_dem_liggghts export, sourced by bench/bench_liggghts.sh.\n";
  out << "particles=" << e.particles().size() << "\n";
  out << "settle_steps=" << settle_steps << "  # steps spreadlab's settle took (0: not settled)\n";
  put("dt", q.dt_s);
  put("kn", q.kn_n_m);
  put("kt", q.kt_n_m);
  out << "# gamman, gammat: damping per unit effective mass (absolute_damping off), matching our\n"
         "# dashpot 2ζ√(k m_eff) only for a pair of the median radius below; a speed comparison.\n";
  put("gamman", q.gamman_per_s);
  put("gammat", q.gammat_per_s);
  put("median_radius", q.median_radius_m);
  put("mu", q.friction);
  put("mur", q.rolling_friction);
  if (e.options().rolling_stiffness_ratio != 1.0) {
    out << "# note: rolling_stiffness_ratio != 1; epsd2's k_r = k_t r_eff² matches only ratio 1\n";
  }
  put("skin", q.skin_m);
  put("rho", q.density_kg_m3);
  put("g", q.gravity_m_s2);
  out << "# SJKR cohesion energy density, J/m³: half the value that turns the stiffest contact\n"
         "# (wall, largest particle) attractive; no pull-off force, not our DMT γ.\n";
  put("ced", q.cohesion_energy_density_j_m3);
  put("xlo", box.lo.x());
  put("xhi", box.hi.x());
  put("ylo", box.lo.y());
  put("yhi", box.hi.y());
  put("zlo", box.lo.z());
  put("zhi", box.hi.z());
  CloseChecked(out, path);
}

// Touching pairs (minimum image across the periodic axes) and plate contacts (z − r < 0) from
// positions alone, by a cell grid: the same count for either code's particles, so a difference
// in coordination is the codes', not the counters'.
struct ContactCount {
  std::int64_t pairs = 0, walls = 0;
  double Coordination(std::size_t n) const {
    return n ? 2.0 * static_cast<double>(pairs) / static_cast<double>(n) : 0.0;
  }
};

ContactCount CountContacts(const dem::Particles& p, const dem::Box& box) {
  ContactCount count;
  const std::size_t n = p.size();
  if (n == 0) return count;
  const double r_max = *std::max_element(p.r.begin(), p.r.end());
  // The z range of the grid is the particles' own (a lost or flying particle stays counted).
  double z_lo = p.x[0].z(), z_hi = p.x[0].z();
  for (const auto& x : p.x) {
    z_lo = std::min(z_lo, x.z());
    z_hi = std::max(z_hi, x.z());
  }
  const std::array<double, 3> lo{box.lo.x(), box.lo.y(), z_lo};
  const std::array<double, 3> len{box.hi.x() - box.lo.x(), box.hi.y() - box.lo.y(),
                                  std::max(z_hi - z_lo, 2 * r_max)};
  std::array<int, 3> nc;
  for (int a = 0; a < 3; ++a) nc[a] = std::clamp(static_cast<int>(len[a] / (2 * r_max)), 1, 1024);
  auto cell_of = [&](const dem::Vec3& x, int a) {
    const int c = static_cast<int>(std::floor((x[a] - lo[a]) / len[a] * nc[a]));
    return a < 2 ? ((c % nc[a]) + nc[a]) % nc[a] : std::clamp(c, 0, nc[a] - 1);
  };
  auto index = [&](int cx, int cy, int cz) {
    return (static_cast<std::size_t>(cz) * nc[1] + cy) * nc[0] + cx;
  };
  const std::size_t ncell = static_cast<std::size_t>(nc[0]) * nc[1] * nc[2];
  std::vector<std::size_t> start(ncell + 1, 0), members(n), cell(n);
  for (std::size_t i = 0; i < n; ++i) {
    cell[i] = index(cell_of(p.x[i], 0), cell_of(p.x[i], 1), cell_of(p.x[i], 2));
    ++start[cell[i] + 1];
  }
  for (std::size_t c = 0; c < ncell; ++c) start[c + 1] += start[c];
  std::vector<std::size_t> fill(start.begin(), start.end() - 1);
  for (std::size_t i = 0; i < n; ++i) members[fill[cell[i]]++] = i;
  std::vector<std::size_t> near;
  for (std::size_t i = 0; i < n; ++i) {
    if (p.x[i].z() - p.r[i] < 0) ++count.walls;
    const int ci[3] = {cell_of(p.x[i], 0), cell_of(p.x[i], 1), cell_of(p.x[i], 2)};
    // Neighbouring cells, each once (with fewer than 3 cells along an axis offsets repeat).
    near.clear();
    for (int dz = -1; dz <= 1; ++dz) {
      const int cz = ci[2] + dz;
      if (cz < 0 || cz >= nc[2]) continue;
      for (int dy = -1; dy <= 1; ++dy) {
        for (int dx = -1; dx <= 1; ++dx) {
          near.push_back(index((ci[0] + dx + nc[0]) % nc[0], (ci[1] + dy + nc[1]) % nc[1], cz));
        }
      }
    }
    std::sort(near.begin(), near.end());
    near.erase(std::unique(near.begin(), near.end()), near.end());
    for (std::size_t c : near) {
      for (std::size_t k = start[c]; k < start[c + 1]; ++k) {
        const std::size_t j = members[k];
        if (j <= i) continue;
        dem::Vec3 d = p.x[j] - p.x[i];
        for (int a = 0; a < 2; ++a) d[a] -= len[a] * std::round(d[a] / len[a]);
        const double touch = p.r[i] + p.r[j];
        if (d.squaredNorm() < touch * touch) ++count.pairs;
      }
    }
  }
  return count;
}

double BedArea(const dem::Box& box) {
  return (box.hi.x() - box.lo.x()) * (box.hi.y() - box.lo.y());
}

fs::path RestartPath(const fs::path& bed_dir) { return bed_dir / "bed.h5"; }

dem::Engine ReadBed(const fs::path& bed_dir, const dem::DemOptions& options) {
  const fs::path path = RestartPath(bed_dir);
  if (!fs::exists(path)) {
    throw InputError("no bed at '" + path.string() + "' (run `bench_dem_liggghts export` first)");
  }
  return dem::Engine::ReadRestart(path.string(), options);
}

int Export(const Flags& flags) {
  const std::int64_t particles = flags.Int("--particles", 0, 1, 10'000'000);
  if (!flags.Has("--particles")) throw UsageError("--particles is required");
  const fs::path out = flags.String("--out");
  const bool settled = flags.Has("--settled");
  const std::int64_t max_steps = flags.Int("--max-steps", 0, 0, 1'000'000'000);
  fs::create_directories(out);
  dem::SceneOptions s = SettleScene(particles);
  s.max_steps = max_steps;
  const dem::DemOptions options;
  dem::Engine engine = dem::BuildScene(s, options);
  dem::SceneReport report;
  report.converged = false;
  if (settled) report = dem::RunScene(s, engine);
  engine.WriteRestart(RestartPath(out).string());
  WriteDataFile(engine, out / "bed.data");
  const LiggghtsParams q = ParamsFor(engine);
  WriteParams(engine, q, report.steps, out / "params.txt");
  std::printf(
      "export particles=%lld settled=%d settle_steps=%lld settle_simulated_s=%.6g "
      "converged=%d wall_s=%.3g packing_fraction=%.4f dt_s=%.6g\n",
      static_cast<long long>(particles), settled ? 1 : 0, static_cast<long long>(report.steps),
      report.simulated_s, report.converged ? 1 : 0, report.wall_s, report.packing_fraction, q.dt_s);
  return 0;
}

// A fingerprint of a state (FNV-1a over the bits of every position, velocity and spin in
// particle order): an optimisation of the engine must leave it unchanged.
std::uint64_t Fingerprint(const dem::Particles& p) {
  std::uint64_t state = 14695981039346656037ULL;
  for (const std::vector<dem::Vec3>* a : {&p.x, &p.v, &p.w}) {
    for (const dem::Vec3& u : *a) {
      for (int c = 0; c < 3; ++c) {
        std::uint64_t bits;
        std::memcpy(&bits, &u[c], sizeof bits);
        for (int b = 0; b < 8; ++b) state = (state ^ ((bits >> (8 * b)) & 0xff)) * 1099511628211ULL;
      }
    }
  }
  return state;
}

// The engine's time per part of the step, as one line after a run's.
void PrintProfile(const dem::StepTimings& tm) {
  std::printf(
      "spreadlab_profile drift_s=%.3g rebuild_s=%.3g sort_s=%.3g forces_s=%.3g kick_s=%.3g "
      "rebuilds=%lld sorts=%lld\n",
      tm.drift_s, tm.rebuild_s, tm.sort_s, tm.forces_s, tm.kick_s,
      static_cast<long long>(tm.rebuilds), static_cast<long long>(tm.sorts));
}

int Run(const Flags& flags) {
  const fs::path bed = flags.String("--bed");
  const std::int64_t steps = flags.Int("--steps", 0, 1, 1'000'000'000);
  if (!flags.Has("--steps")) throw UsageError("--steps is required");
  const int threads = static_cast<int>(flags.Int("--threads", 1, 1, 1024));
  dem::DemOptions options;
  options.surface_energy_j_m2 = flags.Double("--gamma", 0.0, 0.0, 10.0);
  dem::Engine engine = ReadBed(bed, options);
  omp_set_num_threads(threads);
  const auto t0 = std::chrono::steady_clock::now();
  engine.Run(steps);
  const double wall_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const dem::Particles& p = engine.particles();
  const dem::BedPacking packing =
      dem::MeasureBed(p, BedArea(engine.box()), dem::SizeDistribution{}.median_m);
  const ContactCount contacts = CountContacts(p, engine.box());
  const dem::Diagnostics diag = engine.Diagnose();
  const std::uint64_t state = Fingerprint(p);
  std::printf(
      "spreadlab particles=%zu steps=%lld threads=%d gamma_j_m2=%g wall_s=%.4g "
      "particle_steps_per_s=%.4g packing_fraction=%.4f bed_height_m=%.4g coordination=%.3f "
      "wall_contacts=%lld list_pairs=%lld rebuilds=%lld state=%016llx\n",
      p.size(), static_cast<long long>(steps), threads, options.surface_energy_j_m2, wall_s,
      static_cast<double>(p.size()) * static_cast<double>(steps) / wall_s, packing.packing_fraction,
      packing.height_m, contacts.Coordination(p.size()), static_cast<long long>(contacts.walls),
      static_cast<long long>(diag.list_pairs), static_cast<long long>(diag.rebuilds),
      static_cast<unsigned long long>(state));
  PrintProfile(engine.timings());
  return 0;
}

// One atom of a dump snapshot.
struct DumpAtom {
  std::int64_t id = 0;
  dem::Vec3 x = dem::Vec3::Zero();
  double r = 0;
};

// The last complete snapshot of a LAMMPS/LIGGGHTS `dump custom` text file with (at least) the
// columns id x y z radius, in any order.
std::vector<DumpAtom> ReadLastSnapshot(const fs::path& path) {
  std::ifstream in(path);
  if (!in) throw InputError("cannot read dump '" + path.string() + "'");
  const std::string what = "dump '" + path.string() + "'";
  std::vector<DumpAtom> last;
  bool found = false;
  std::int64_t count = -1;
  for (std::string line; std::getline(in, line);) {
    if (line.rfind("ITEM: NUMBER OF ATOMS", 0) == 0) {
      if (!std::getline(in, line)) break;
      std::istringstream number(line);
      if (!(number >> count) || count < 0) {
        throw InputError(what + ": unreadable atom count '" + line + "'");
      }
    } else if (line.rfind("ITEM: ATOMS", 0) == 0) {
      if (count < 0) throw InputError(what + ": ATOMS before NUMBER OF ATOMS");
      std::istringstream header(line.substr(11));
      std::map<std::string, int> col;
      int ncol = 0;
      for (std::string name; header >> name;) col[name] = ncol++;
      for (const char* need : {"id", "x", "y", "z", "radius"}) {
        if (!col.count(need)) throw InputError(what + ": no column '" + need + "'");
      }
      std::vector<DumpAtom> atoms(static_cast<std::size_t>(count));
      std::vector<double> v(static_cast<std::size_t>(ncol));
      bool complete = true;
      for (auto& atom : atoms) {
        if (!std::getline(in, line)) {
          complete = false;
          break;
        }
        std::istringstream row(line);
        for (auto& value : v) row >> value;
        if (!row) throw InputError(what + ": short or unreadable atom line '" + line + "'");
        atom.id = static_cast<std::int64_t>(v[static_cast<std::size_t>(col["id"])]);
        atom.x =
            dem::Vec3(v[static_cast<std::size_t>(col["x"])], v[static_cast<std::size_t>(col["y"])],
                      v[static_cast<std::size_t>(col["z"])]);
        atom.r = v[static_cast<std::size_t>(col["radius"])];
      }
      if (!complete) break;  // a snapshot cut short (a run that died): keep the previous one
      last = std::move(atoms);
      found = true;
      count = -1;
    }
  }
  if (!found) throw InputError(what + ": no complete snapshot");
  return last;
}

int Packing(const Flags& flags) {
  const fs::path dump = flags.String("--dump");
  const fs::path bed_dir = flags.String("--bed");
  const dem::DemOptions options;
  const dem::Engine bed = ReadBed(bed_dir, options);
  const dem::Particles& b = bed.particles();
  // The bed's radius by id, to check that LIGGGHTS ran exactly our particles.
  std::int64_t max_id = 0;
  for (std::int64_t id : b.id) max_id = std::max(max_id, id);
  std::vector<double> radius_of(static_cast<std::size_t>(max_id) + 1, -1.0);
  for (std::size_t i = 0; i < b.size(); ++i) radius_of[static_cast<std::size_t>(b.id[i])] = b.r[i];
  const std::vector<DumpAtom> atoms = ReadLastSnapshot(dump);
  dem::Particles p;
  double worst_radius_error = 0.0;
  for (const DumpAtom& a : atoms) {
    const std::int64_t id = a.id - 1;
    if (id < 0 || id > max_id || radius_of[static_cast<std::size_t>(id)] < 0) {
      throw InputError("dump '" + dump.string() + "': atom id " + std::to_string(a.id) +
                       " is not a particle of the bed in '" + bed_dir.string() + "'");
    }
    const double r = radius_of[static_cast<std::size_t>(id)];
    worst_radius_error = std::max(worst_radius_error, std::abs(a.r - r) / r);
    p.Add(a.x, dem::Vec3::Zero(), r, options.density_kg_m3);
  }
  // The dump is written with %.17g (bed.in), so radii must come back exactly; 1e-9 allows for a
  // dump written with fewer digits than that only if someone changes bed.in.
  if (worst_radius_error > 1e-9) {
    char buf[160];
    std::snprintf(buf, sizeof buf, "': radii differ from the bed's by up to %.3g (relative)",
                  worst_radius_error);
    throw InputError("dump '" + dump.string() + buf);
  }
  const dem::BedPacking packing =
      dem::MeasureBed(p, BedArea(bed.box()), dem::SizeDistribution{}.median_m);
  const ContactCount contacts = CountContacts(p, bed.box());
  std::printf(
      "liggghts particles=%zu lost=%lld packing_fraction=%.4f bed_height_m=%.4g "
      "coordination=%.3f wall_contacts=%lld\n",
      p.size(), static_cast<long long>(b.size()) - static_cast<long long>(p.size()),
      packing.packing_fraction, packing.height_m, contacts.Coordination(p.size()),
      static_cast<long long>(contacts.walls));
  return 0;
}

pipeline::SceneConfig SpreadScene(const Flags& flags) {
  const double gamma = flags.Double("--gamma", 0.0, 0.0, 1000.0);
  pipeline::SceneConfig c =
      pipeline::LoadScene(flags.String("--scene"), {"dem.surface_energy=" + std::to_string(gamma)});
  if (c.scene.kind != dem::SceneKind::kSpread) throw InputError("not a spread scene");
  const dem::ToolShape t = c.spread.tool.shape;
  if (t != dem::ToolShape::kBlade45 && t != dem::ToolShape::kBlade90) {
    throw InputError("the LIGGGHTS comparison meshes blade45 and blade90 only");
  }
  return c;
}

// The tool's profile at x0, extruded over y ∈ [0, w], as an ASCII STL (its two long faces and
// top; no end caps: the width is periodic). Height above the gap: `height`.
void WriteBladeStl(const dem::ToolOptions& t, double x0, double w, double height,
                   const fs::path& path) {
  const double g = t.gap_m, top = g + height, th = t.thickness_m;
  std::vector<std::array<double, 2>> v;  // counter-clockwise in x–z, as dem::ToolProfile
  if (t.shape == dem::ToolShape::kBlade45) {
    v = {{0, g}, {0, top}, {-th, top}, {-th, g + th}};
  } else {
    v = {{0, g}, {0, top}, {-th, top}, {-th, g}};
  }
  std::ofstream out = OpenForWrite(path);
  char line[256];
  out << "solid blade\n";
  auto facet = [&](const dem::Vec3& a, const dem::Vec3& b, const dem::Vec3& c) {
    const dem::Vec3 n = (b - a).cross(c - a).normalized();
    std::snprintf(line, sizeof line, "facet normal %.9g %.9g %.9g\n outer loop\n", n.x(), n.y(),
                  n.z());
    out << line;
    for (const dem::Vec3* q : {&a, &b, &c}) {
      std::snprintf(line, sizeof line, "  vertex %.17g %.17g %.17g\n", q->x(), q->y(), q->z());
      out << line;
    }
    out << " endloop\nendfacet\n";
  };
  // Each face cut into squares of at most `edge` (LIGGGHTS's mesh neighbour lists fail an
  // assertion on elements as large as the periodic width).
  const double edge = 50e-6;
  const int ny = std::max(1, static_cast<int>(std::ceil(w / edge)));
  for (std::size_t k = 0; k < v.size(); ++k) {
    const auto& a = v[k];
    const auto& b = v[(k + 1) % v.size()];
    const double len = std::hypot(b[0] - a[0], b[1] - a[1]);
    const int ns = std::max(1, static_cast<int>(std::ceil(len / edge)));
    for (int i = 0; i < ns; ++i) {
      const double t0 = static_cast<double>(i) / ns, t1 = static_cast<double>(i + 1) / ns;
      const double xa = x0 + a[0] + t0 * (b[0] - a[0]), za = a[1] + t0 * (b[1] - a[1]);
      const double xb = x0 + a[0] + t1 * (b[0] - a[0]), zb = a[1] + t1 * (b[1] - a[1]);
      for (int j = 0; j < ny; ++j) {
        const double y0 = w * j / ny, y1 = w * (j + 1) / ny;
        const dem::Vec3 p00(xa, y0, za), p01(xa, y1, za), p10(xb, y0, zb), p11(xb, y1, zb);
        // Outward normals: the profile is counter-clockwise in x–z, y runs into the page.
        facet(p00, p01, p11);
        facet(p00, p11, p10);
      }
    }
  }
  out << "endsolid blade\n";
  CloseChecked(out, path);
}

int SpreadExport(const Flags& flags) {
  const pipeline::SceneConfig c = SpreadScene(flags);
  const fs::path out = flags.String("--out");
  fs::create_directories(out);
  dem::PileReport pile;
  const dem::Engine e = dem::PrepareBed(c.spread, c.dem, RestartPath(out), &pile);
  const dem::SpreadOptions& s = c.spread;
  const double x_start = dem::ToolStart(s, e.particles());
  // The blade above the gap: over any pile here, and above the 45° bevel.
  const double height = std::max(1.5e-3, c.spread.tool.thickness_m + 0.5e-3);
  const double dt = e.time_step().dt_s, v = s.tool.speed_m_s;
  // LIGGGHTS's box: from behind the blade's back to the sink (particles crossing it are lost,
  // as ours are removed there), up to above the blade.
  const dem::Vec3 lo(x_start - s.tool.thickness_m - 0.2e-3, 0, 0);
  const dem::Vec3 hi(s.sink_m(), s.width_y_m, s.tool.gap_m + height + 0.4e-3);
  WriteDataFile(e, out / "bed.data", std::make_pair(lo, hi));
  WriteBladeStl(s.tool, x_start, s.width_y_m, height, out / "blade.stl");
  const LiggghtsParams q = ParamsFor(e);
  WriteParams(e, q, 0, out / "params.txt");
  std::ofstream p(out / "params.txt", std::ios::app);
  char line[256];
  auto put = [&](const char* name, double value) {
    std::snprintf(line, sizeof line, "%s=%.17g\n", name, value);
    p << line;
  };
  p << "# spreading: the box above replaced by this one, the blade and its steps\n";
  put("xlo", lo.x());
  put("xhi", hi.x());
  put("zhi", hi.z());
  put("speed", v);
  // The back wall x = 0 stays until the blade's edge passes it (as in dem::RunSpread); the
  // blade stops with its front just inside the box's end (ours goes 2 r_max past the sink).
  const auto n_back = static_cast<std::int64_t>(std::ceil(-x_start / (v * dt)));
  const auto n_travel =
      static_cast<std::int64_t>(std::floor((s.sink_m() - 1e-6 - x_start) / (v * dt))) - n_back;
  p << "n_back=" << n_back << "\nn_travel=" << n_travel << "\n";
  p.close();
  std::printf(
      "spread-export particles=%zu bed_reused=%d x_start_m=%.6g dt_s=%.6g n_back=%lld "
      "n_travel=%lld\n",
      e.particles().size(), pile.reused ? 1 : 0, x_start, dt, static_cast<long long>(n_back),
      static_cast<long long>(n_travel));
  return 0;
}

int SpreadRun(const Flags& flags) {
  pipeline::SceneConfig c = SpreadScene(flags);
  c.spread.freeze = !flags.Has("--no-freeze");
  const fs::path bed = RestartPath(flags.String("--bed"));
  if (!fs::exists(bed)) throw InputError("no bed at '" + bed.string() + "' (spread-export first)");
  omp_set_num_threads(static_cast<int>(flags.Int("--threads", 1, 1, 1024)));
  dem::Engine e = dem::PrepareBed(c.spread, c.dem, bed);
  const auto t0 = std::chrono::steady_clock::now();
  const dem::SpreadReport r = dem::RunSpread(c.spread, e);
  const double wall_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const layer::Moments m = layer::ComputeMoments(r.map);
  std::printf(
      "spreadlab threads=%d freeze=%d wall_s=%.4g steps=%lld settle_steps=%lld deposited=%lld "
      "removed=%lld active_mean=%.0f mean_um=%.4f variance_um2=%.4f state=%016llx\n",
      omp_get_max_threads(), c.spread.freeze ? 1 : 0, wall_s, static_cast<long long>(r.steps),
      static_cast<long long>(r.settle_steps), static_cast<long long>(r.deposited),
      static_cast<long long>(r.removed),
      r.steps > 0 ? r.particle_steps_per_s * r.wall_s / static_cast<double>(r.steps) : 0.0,
      m.mean_um, m.variance_um2, static_cast<unsigned long long>(Fingerprint(e.particles())));
  PrintProfile(e.timings());
  return 0;
}

int SpreadLayer(const Flags& flags) {
  const pipeline::SceneConfig c = SpreadScene(flags);
  const std::vector<DumpAtom> atoms = ReadLastSnapshot(flags.String("--dump"));
  dem::Particles p;
  std::int64_t deposited = 0;
  for (const DumpAtom& a : atoms) {
    p.Add(a.x, dem::Vec3::Zero(), a.r, c.dem.density_kg_m3);
    if (a.x.x() >= c.spread.build_start_m() && a.x.x() < c.spread.build_end_m()) ++deposited;
  }
  const layer::Moments m =
      layer::ComputeMoments(dem::ProjectToDepthMap(p, dem::LayerGrid(c.spread)));
  std::printf("liggghts particles=%zu deposited=%lld mean_um=%.4f variance_um2=%.4f\n", p.size(),
              static_cast<long long>(deposited), m.mean_um, m.variance_um2);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    const std::string command = argc > 1 ? argv[1] : "";
    if (command == "export") {
      return Export(Flags(argc, argv, {"--particles", "--out", "--max-steps"}, {"--settled"}));
    }
    if (command == "run") {
      return Run(Flags(argc, argv, {"--bed", "--steps", "--threads", "--gamma"}, {}));
    }
    if (command == "packing") return Packing(Flags(argc, argv, {"--dump", "--bed"}, {}));
    if (command == "spread-export")
      return SpreadExport(Flags(argc, argv, {"--scene", "--out", "--gamma"}, {}));
    if (command == "spread-run") {
      return SpreadRun(
          Flags(argc, argv, {"--scene", "--bed", "--threads", "--gamma"}, {"--no-freeze"}));
    }
    if (command == "spread-layer")
      return SpreadLayer(Flags(argc, argv, {"--scene", "--dump", "--gamma"}, {}));
    throw UsageError(command.empty() ? "no subcommand" : "unknown subcommand '" + command + "'");
  } catch (const UsageError& e) {
    std::fprintf(stderr, "bench_dem_liggghts: %s\n%s", e.what(), kUsage);
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_dem_liggghts: error: %s\n", e.what());
    return 1;
  } catch (...) {
    // HDF5's C++ exceptions do not derive from std::exception.
    std::fprintf(stderr, "bench_dem_liggghts: error: a library failed (unreadable HDF5 file?)\n");
    return 1;
  }
}
