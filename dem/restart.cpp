// Restart files: the whole state of an engine, to continue a run bit-identically.

#include <algorithm>
#include <cmath>
#include <type_traits>

#include "dem/engine.h"
#include "layer/error.h"
#include "layer/hdf5_util.h"

namespace spreadlab::dem {

namespace {

void PutVec3(H5::H5File& f, const std::string& name, const std::vector<Vec3>& v) {
  std::vector<double> flat(3 * v.size());
  for (std::size_t i = 0; i < v.size(); ++i) {
    for (int a = 0; a < 3; ++a) flat[3 * i + static_cast<std::size_t>(a)] = v[i][a];
  }
  hsize_t dims[1] = {flat.size()};
  f.createDataSet(name, H5::PredType::IEEE_F64LE, H5::DataSpace(1, dims), h5::Untimed())
      .write(flat.data(), H5::PredType::NATIVE_DOUBLE);
}
template <typename T>
void PutArray(H5::H5File& f, const std::string& name, const std::vector<T>& v) {
  const H5::PredType& disk =
      std::is_same_v<T, double> ? H5::PredType::IEEE_F64LE : H5::PredType::STD_I64LE;
  const H5::PredType& mem =
      std::is_same_v<T, double> ? H5::PredType::NATIVE_DOUBLE : H5::PredType::NATIVE_INT64;
  hsize_t dims[1] = {v.size()};
  f.createDataSet(name, disk, H5::DataSpace(1, dims), h5::Untimed()).write(v.data(), mem);
}
template <typename T>
std::vector<T> GetArray(const H5::H5File& f, const std::string& name, const std::string& what) {
  if (!f.nameExists(name))
    throw InputError(what + ": no dataset /" + name + " (not a spreadlab restart file)");
  H5::DataSet ds = f.openDataSet(name);
  std::vector<T> v(static_cast<std::size_t>(ds.getSpace().getSimpleExtentNpoints()));
  if (!v.empty()) {
    ds.read(v.data(),
            std::is_same_v<T, double> ? H5::PredType::NATIVE_DOUBLE : H5::PredType::NATIVE_INT64);
  }
  return v;
}
std::vector<Vec3> GetVec3(const H5::H5File& f, const std::string& name, const std::string& what) {
  const std::vector<double> flat = GetArray<double>(f, name, what);
  if (flat.size() % 3) throw InputError(what + ": /" + name + " is not a list of 3-vectors");
  std::vector<Vec3> v(flat.size() / 3);
  for (std::size_t i = 0; i < v.size(); ++i)
    v[i] = Vec3(flat[3 * i], flat[3 * i + 1], flat[3 * i + 2]);
  return v;
}

}  // namespace

void Engine::WriteRestart(const std::string& path) const {
  if (tool_ || std::isfinite(sink_x_) || std::isfinite(ceiling_z_)) {
    throw InputError(
        "restart files of a scene with a tool or a sink are not supported (write "
        "the restart before the tool is set)");
  }
  h5::WriteAtomically(path, [&](H5::H5File& f) {
    PutVec3(f, "x", p_.x);
    PutVec3(f, "v", p_.v);
    PutVec3(f, "w", p_.w);
    PutVec3(f, "f", p_.f);
    PutVec3(f, "t", p_.t);
    PutVec3(f, "f_ext", p_.f_ext);
    PutArray(f, "r", p_.r);
    PutArray(f, "m", p_.m);
    PutArray(f, "inv_m", p_.inv_m);
    PutArray(f, "inv_i", p_.inv_i);
    PutArray(f, "id", p_.id);
    std::vector<double> walls;
    for (const Plane& w : walls_) {
      for (int a = 0; a < 3; ++a) walls.push_back(w.normal[a]);
      walls.push_back(w.offset);
      for (int a = 0; a < 3; ++a) walls.push_back(w.velocity[a]);
    }
    PutArray(f, "walls", walls);
    std::vector<double> box = {image_.box.lo[0],
                               image_.box.lo[1],
                               image_.box.lo[2],
                               image_.box.hi[0],
                               image_.box.hi[1],
                               image_.box.hi[2],
                               double(image_.box.periodic[0]),
                               double(image_.box.periodic[1]),
                               double(image_.box.periodic[2])};
    PutArray(f, "box", box);
    PutArray(f, "nbr_start", list_.start);
    PutArray(f, "nbr", list_.partners);
    PutVec3(f, "hist_t", slots_.hist_t);
    PutVec3(f, "hist_r", slots_.hist_r);
    PutVec3(f, "wall_hist_t", wall_contacts_.hist_t);
    PutVec3(f, "wall_hist_r", wall_contacts_.hist_r);
    PutVec3(f, "x_at_build", x_at_build_);
    PutArray(f, "clock", std::vector<double>{time_s_, law_.dt.dt_s});
    PutArray(f, "counters", std::vector<std::int64_t>{step_, rebuilds_});
    PutArray(f, "list_reach", std::vector<double>{law_.search_extra});
  });
}

Engine Engine::ReadRestart(const std::string& path, const DemOptions& options) {
  const std::string what = "restart '" + path + "'";
  H5::H5File f = h5::OpenForRead(path);
  Engine e;
  std::vector<double> list_reach;
  try {
    e.o_ = options;
    e.o_.Check();
    Particles& p = e.p_;
    p.x = GetVec3(f, "x", what);
    p.v = GetVec3(f, "v", what);
    p.w = GetVec3(f, "w", what);
    p.f = GetVec3(f, "f", what);
    p.t = GetVec3(f, "t", what);
    p.f_ext = GetVec3(f, "f_ext", what);
    p.r = GetArray<double>(f, "r", what);
    p.m = GetArray<double>(f, "m", what);
    p.inv_m = GetArray<double>(f, "inv_m", what);
    p.inv_i = GetArray<double>(f, "inv_i", what);
    p.id = GetArray<std::int64_t>(f, "id", what);
    const std::size_t n = p.r.size();
    if (n == 0 || p.x.size() != n || p.v.size() != n || p.w.size() != n || p.f.size() != n ||
        p.t.size() != n || p.f_ext.size() != n || p.m.size() != n || p.inv_m.size() != n ||
        p.inv_i.size() != n || p.id.size() != n) {
      throw InputError(what + ": particle arrays differ in length (damaged file)");
    }
    // Every value the next step reads is finite, every radius and mass positive.
    for (std::size_t i = 0; i < n; ++i) {
      const bool finite = p.x[i].allFinite() && p.v[i].allFinite() && p.w[i].allFinite() &&
                          p.f[i].allFinite() && p.t[i].allFinite() && p.f_ext[i].allFinite() &&
                          std::isfinite(p.inv_m[i]) && std::isfinite(p.inv_i[i]);
      if (!finite || !(p.r[i] > 0 && p.r[i] < 1) || !(p.m[i] > 0 && std::isfinite(p.m[i]))) {
        throw InputError(what + ": particle " + std::to_string(i) +
                         " has a non-finite or non-positive value (damaged file)");
      }
    }
    const std::vector<double> walls = GetArray<double>(f, "walls", what);
    if (walls.size() % 7) throw InputError(what + ": /walls has the wrong size (damaged file)");
    for (std::size_t k = 0; k + 7 <= walls.size(); k += 7) {
      e.walls_.push_back({Vec3(walls[k], walls[k + 1], walls[k + 2]), walls[k + 3],
                          Vec3(walls[k + 4], walls[k + 5], walls[k + 6])});
    }
    for (double v : walls) {
      if (!std::isfinite(v)) throw InputError(what + ": /walls is not finite (damaged file)");
    }
    const std::vector<double> box = GetArray<double>(f, "box", what);
    if (box.size() != 9) throw InputError(what + ": /box has the wrong size");
    e.image_.box.lo = Vec3(box[0], box[1], box[2]);
    e.image_.box.hi = Vec3(box[3], box[4], box[5]);
    if (!e.image_.box.lo.allFinite() || !e.image_.box.hi.allFinite() ||
        !((e.image_.box.hi - e.image_.box.lo).minCoeff() > 0) ||
        (e.image_.box.hi - e.image_.box.lo).maxCoeff() > 1e3) {
      throw InputError(what + ": /box is not a finite box of positive size (damaged file)");
    }
    for (std::size_t i = 0; i < n; ++i) {
      for (int a = 0; a < 3; ++a) {
        const double len = e.image_.box.hi[a] - e.image_.box.lo[a];
        if (p.x[i][a] < e.image_.box.lo[a] - len || p.x[i][a] > e.image_.box.hi[a] + len) {
          throw InputError(what + ": particle " + std::to_string(i) +
                           " lies outside the box (damaged file)");
        }
      }
    }
    Box b = e.image_.box;
    b.periodic = {box[6] != 0, box[7] != 0, box[8] != 0};
    e.image_ = BoxImage(b);
    e.list_.start = GetArray<std::int64_t>(f, "nbr_start", what);
    e.list_.partners = GetArray<std::int64_t>(f, "nbr", what);
    e.slots_.hist_t = GetVec3(f, "hist_t", what);
    e.slots_.hist_r = GetVec3(f, "hist_r", what);
    e.wall_contacts_.hist_t = GetVec3(f, "wall_hist_t", what);
    e.wall_contacts_.hist_r = GetVec3(f, "wall_hist_r", what);
    e.x_at_build_ = GetVec3(f, "x_at_build", what);
    if (e.list_.start.size() != n + 1 || e.slots_.hist_t.size() != e.list_.partners.size() ||
        e.slots_.hist_r.size() != e.list_.partners.size() || e.x_at_build_.size() != n ||
        e.wall_contacts_.hist_t.size() != n * e.walls_.size() ||
        e.wall_contacts_.hist_r.size() != n * e.walls_.size()) {
      throw InputError(what + ": neighbour list or history has the wrong size (damaged file)");
    }
    // The list: offsets rising from 0 to its length, each entry another particle.
    bool list_ok = e.list_.start.front() == 0 &&
                   e.list_.start.back() == static_cast<std::int64_t>(e.list_.partners.size());
    for (std::size_t i = 0; list_ok && i < n; ++i)
      list_ok = e.list_.start[i] <= e.list_.start[i + 1];
    for (std::int64_t j : e.list_.partners)
      list_ok = list_ok && j >= 0 && j < static_cast<std::int64_t>(n);
    for (const Vec3& h : e.slots_.hist_t) list_ok = list_ok && h.allFinite();
    for (const Vec3& h : e.slots_.hist_r) list_ok = list_ok && h.allFinite();
    for (const Vec3& h : e.wall_contacts_.hist_t) list_ok = list_ok && h.allFinite();
    for (const Vec3& h : e.wall_contacts_.hist_r) list_ok = list_ok && h.allFinite();
    for (const Vec3& x : e.x_at_build_) list_ok = list_ok && x.allFinite();
    if (!list_ok) throw InputError(what + ": neighbour list or history is damaged");
    const std::vector<double> clock = GetArray<double>(f, "clock", what);
    const std::vector<std::int64_t> counters = GetArray<std::int64_t>(f, "counters", what);
    if (clock.size() != 2 || counters.size() != 2) throw InputError(what + ": damaged clock");
    if (!std::isfinite(clock[0]) || !(clock[1] > 0) || counters[0] < 0 || counters[1] < 0)
      throw InputError(what + ": damaged clock");
    {  // ids: the keys of the contact histories, each below 2³¹ and used once
      std::vector<std::int64_t> ids = p.id;
      std::sort(ids.begin(), ids.end());
      if (ids.front() < 0 || ids.back() >= (std::int64_t{1} << 31) ||
          std::adjacent_find(ids.begin(), ids.end()) != ids.end())
        throw InputError(what + ": particle ids are not distinct non-negative ids (damaged file)");
    }
    e.time_s_ = clock[0];
    e.step_ = counters[0];
    e.rebuilds_ = counters[1];
    if (f.nameExists("list_reach")) list_reach = GetArray<double>(f, "list_reach", what);
    double r_min = p.r[0];
    for (double r : p.r) r_min = std::min(r_min, r);
    e.law_ = RunLaw::Make(e.o_, r_min);
    if (e.law_.dt.dt_s != clock[1]) {
      throw InputError(what + ": written with a time step of " + std::to_string(clock[1]) +
                       " s, the options give " + std::to_string(e.law_.dt.dt_s) +
                       " s (use the run's config)");
    }
  } catch (const H5::Exception& ex) {
    throw InputError(what + ": " + ex.getDetailMsg() + " (damaged file)");
  }
  // A list built for a shorter reach (the run that wrote the file had no adhesion range, or a
  // smaller skin) would miss pairs: rebuild it, keeping the histories.
  if (list_reach.size() != 1 || list_reach[0] != e.law_.search_extra) {
    e.BuildNeighbors();
  } else {
    e.slots_.Prepare(e.list_, e.p_, e.FrozenOrNull());  // refilled by the next step
  }
  e.MarkContactsLive();
  return e;
}

}  // namespace spreadlab::dem
