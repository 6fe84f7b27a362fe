// libFuzzer target for the HDF5 readers, one binary per reader (FUZZ_READER_*): depth maps
// (`stats`, `xray synth --depth-map`, pipeline layers), frame stacks (`invert --frames`, with
// every role through the whole ingest), restart files and stored beds (`simulate
// --restart-from`), and transmission maps (`invert --transmission`).
//
// The input is not the file's bytes but a text description of a file, which this target writes
// with libhdf5 and hands to the reader: one item per line,
//   group PATH
//   dataset PATH TYPE DIMS [V,V,…]      TYPE u8 u16 i16 u32 i32 i64 f32 f64; DIMS "-" (scalar)
//                                       or AxBxC; the values, cycled to fill (nan, inf allowed)
//   attr PATH NAME TYPE V[,V,…]         on a group or dataset; TYPE str takes the rest as text
// Structure-aware inputs reach every branch of our readers (names, ranks, shapes, dtypes,
// attributes, values) in a few mutations; the bytes of a damaged file are libhdf5's own parser's
// business, fuzzed by its project, and the truncated and damaged files users make are in the
// bad-input test. Run with -write_seeds=DIR to write this reader's valid seeds (from the
// project's own writers) to DIR in this format.
//
// Oracle (fuzz_common.h): the reader returns or throws InputError.

#include <hdf5.h>

#include <cmath>
#include <cstring>
#include <iostream>
#include <limits>
#include <map>
#include <sstream>
#include <vector>

#include "dem/engine.h"
#include "dem/options.h"
#include "fuzz_common.h"
#include "layer/depth_map.h"
#include "layer/error.h"
#include "layer/stats.h"
#include "pipeline/invert_stage.h"
#include "xray/beam.h"
#include "xray/forward_model.h"
#include "xray/frames.h"
#include "xray/ingest.h"
#include "xray/inversion.h"
#include "xray/material.h"

namespace {

using namespace spreadlab;

constexpr std::size_t kMaxElements = 1 << 16;  // per dataset
constexpr std::size_t kMaxTotal = 1 << 18;     // per file
constexpr int kMaxLines = 64;

hid_t TypeOf(const std::string& t) {
  static const std::map<std::string, hid_t> types = {
      {"u8", H5T_STD_U8LE},    {"u16", H5T_STD_U16LE}, {"i16", H5T_STD_I16LE},
      {"u32", H5T_STD_U32LE},  {"i32", H5T_STD_I32LE}, {"i64", H5T_STD_I64LE},
      {"f32", H5T_IEEE_F32LE}, {"f64", H5T_IEEE_F64LE}};
  const auto it = types.find(t);
  return it == types.end() ? H5I_INVALID_HID : it->second;
}

std::vector<double> ParseValues(const std::string& text) {
  std::vector<double> v;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',') && v.size() < kMaxElements) {
    v.push_back(std::strtod(item.c_str(), nullptr));
  }
  return v;
}

// Dimensions "AxBxC" (or "-" for a scalar); false if malformed or too large.
bool ParseDims(const std::string& text, std::vector<hsize_t>& dims) {
  dims.clear();
  if (text == "-") return true;
  std::stringstream ss(text);
  std::string item;
  std::size_t total = 1;
  while (std::getline(ss, item, 'x')) {
    if (item.empty() || item.size() > 6 || dims.size() >= 4) return false;
    const unsigned long d = std::strtoul(item.c_str(), nullptr, 10);
    total *= d == 0 ? 1 : d;
    if (d > 4096 || total > kMaxElements) return false;
    dims.push_back(d);
  }
  return !dims.empty();
}

// Writes the file the description gives; items that do not parse are left out.
void WriteDescribed(const std::string& text, const std::filesystem::path& path) {
  const hid_t file = H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
  if (file < 0) return;
  const hid_t lcpl = H5Pcreate(H5P_LINK_CREATE);
  H5Pset_create_intermediate_group(lcpl, 1);
  std::stringstream in(text);
  std::string line;
  std::size_t total = 0;
  for (int n = 0; n < kMaxLines && std::getline(in, line); ++n) {
    std::stringstream ls(line);
    std::string kind, obj;
    ls >> kind >> obj;
    if (obj.empty()) continue;
    if (kind == "group") {
      const hid_t g = H5Gcreate2(file, obj.c_str(), lcpl, H5P_DEFAULT, H5P_DEFAULT);
      if (g >= 0) H5Gclose(g);
    } else if (kind == "dataset") {
      std::string type, dims_text, values;
      ls >> type >> dims_text >> values;
      std::vector<hsize_t> dims;
      const hid_t t = TypeOf(type);
      if (t == H5I_INVALID_HID || !ParseDims(dims_text, dims)) continue;
      std::size_t count = 1;
      for (hsize_t k : dims) count *= k;
      if ((total += count) > kMaxTotal) continue;
      const hid_t space =
          dims.empty() ? H5Screate(H5S_SCALAR)
                       : H5Screate_simple(static_cast<int>(dims.size()), dims.data(), nullptr);
      const hid_t d = H5Dcreate2(file, obj.c_str(), t, space, lcpl, H5P_DEFAULT, H5P_DEFAULT);
      if (d >= 0) {
        std::vector<double> v = ParseValues(values), full(count, 0.0);
        for (std::size_t i = 0; i < count && !v.empty(); ++i) full[i] = v[i % v.size()];
        if (count > 0) {
          H5Dwrite(d, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, full.data());
        }
        H5Dclose(d);
      }
      H5Sclose(space);
    } else if (kind == "attr") {
      std::string name, type;
      ls >> name >> type;
      std::string rest;
      std::getline(ls, rest);
      if (!rest.empty() && rest[0] == ' ') rest.erase(0, 1);
      if (name.empty() || H5Oexists_by_name(file, obj.c_str(), H5P_DEFAULT) <= 0) continue;
      if (H5Aexists_by_name(file, obj.c_str(), name.c_str(), H5P_DEFAULT) != 0) continue;
      if (type == "str") {
        const hid_t st = H5Tcopy(H5T_C_S1);
        H5Tset_size(st, rest.empty() ? 1 : rest.size());
        const hid_t space = H5Screate(H5S_SCALAR);
        const hid_t a = H5Acreate_by_name(file, obj.c_str(), name.c_str(), st, space, H5P_DEFAULT,
                                          H5P_DEFAULT, H5P_DEFAULT);
        if (a >= 0) {
          std::string buf = rest.empty() ? std::string(1, '\0') : rest;
          H5Awrite(a, st, buf.data());
          H5Aclose(a);
        }
        H5Sclose(space);
        H5Tclose(st);
        continue;
      }
      const hid_t t = TypeOf(type);
      std::vector<double> v = ParseValues(rest);
      if (t == H5I_INVALID_HID || v.empty()) continue;
      const hsize_t n = v.size();
      const hid_t space = n == 1 ? H5Screate(H5S_SCALAR) : H5Screate_simple(1, &n, nullptr);
      const hid_t a = H5Acreate_by_name(file, obj.c_str(), name.c_str(), t, space, H5P_DEFAULT,
                                        H5P_DEFAULT, H5P_DEFAULT);
      if (a >= 0) {
        H5Awrite(a, H5T_NATIVE_DOUBLE, v.data());
        H5Aclose(a);
      }
      H5Sclose(space);
    }
  }
  H5Pclose(lcpl);
  H5Fclose(file);
}

// --- -write_seeds: a real file of the project's writers, described in the format above ------

std::string TypeName(hid_t t) {
  const H5T_class_t c = H5Tget_class(t);
  const std::size_t size = H5Tget_size(t);
  if (c == H5T_FLOAT) return size == 4 ? "f32" : "f64";
  if (c == H5T_INTEGER) {
    const bool sign = H5Tget_sign(t) == H5T_SGN_2;
    if (size == 1) return "u8";
    if (size == 2) return sign ? "i16" : "u16";
    if (size == 4) return sign ? "i32" : "u32";
    return "i64";
  }
  if (c == H5T_STRING) return "str";
  return "";
}

std::string Join(const std::vector<double>& v) {
  std::string s;
  char buf[32];
  for (std::size_t i = 0; i < v.size(); ++i) {
    std::snprintf(buf, sizeof buf, "%s%.17g", i ? "," : "", v[i]);
    s += buf;
  }
  return s;
}

void DescribeAttributes(hid_t obj, const std::string& path, std::ostream& out) {
  const int n = H5Aget_num_attrs(obj);
  for (int k = 0; k < n; ++k) {
    const hid_t a = H5Aopen_by_idx(obj, ".", H5_INDEX_NAME, H5_ITER_INC, static_cast<hsize_t>(k),
                                   H5P_DEFAULT, H5P_DEFAULT);
    char name[256];
    H5Aget_name(a, sizeof name, name);
    const hid_t t = H5Aget_type(a);
    const std::string type = TypeName(t);
    const hid_t space = H5Aget_space(a);
    const auto count = static_cast<std::size_t>(H5Sget_simple_extent_npoints(space));
    if (type == "str" && H5Tis_variable_str(t) <= 0) {
      std::string s(H5Tget_size(t), '\0');
      H5Aread(a, t, s.data());
      s.resize(std::strlen(s.c_str()));
      out << "attr " << path << " " << name << " str " << s << "\n";
    } else if (!type.empty() && type != "str") {
      std::vector<double> v(count);
      H5Aread(a, H5T_NATIVE_DOUBLE, v.data());
      out << "attr " << path << " " << name << " " << type << " " << Join(v) << "\n";
    }
    H5Sclose(space);
    H5Tclose(t);
    H5Aclose(a);
  }
}

herr_t DescribeObject(hid_t root, const char* name, const H5O_info_t* info, void* data) {
  auto& out = *static_cast<std::ostream*>(data);
  const std::string path = std::string("/") + (std::strcmp(name, ".") == 0 ? "" : name);
  const hid_t obj = H5Oopen(root, name, H5P_DEFAULT);
  if (info->type == H5O_TYPE_GROUP && path != "/") out << "group " << path << "\n";
  if (info->type == H5O_TYPE_DATASET) {
    const hid_t t = H5Dget_type(obj);
    const hid_t space = H5Dget_space(obj);
    const int rank = H5Sget_simple_extent_ndims(space);
    std::vector<hsize_t> dims(static_cast<std::size_t>(rank));
    H5Sget_simple_extent_dims(space, dims.data(), nullptr);
    std::string d = rank == 0 ? "-" : "";
    std::size_t count = 1;
    for (int k = 0; k < rank; ++k) {
      d += (k ? "x" : "") + std::to_string(dims[static_cast<std::size_t>(k)]);
      count *= dims[static_cast<std::size_t>(k)];
    }
    const std::string type = TypeName(t);
    if (!type.empty() && type != "str") {
      std::vector<double> v(count);
      if (count) H5Dread(obj, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, v.data());
      out << "dataset " << path << " " << type << " " << d << " " << Join(v) << "\n";
    }
    H5Sclose(space);
    H5Tclose(t);
  }
  DescribeAttributes(obj, path, out);
  H5Oclose(obj);
  return 0;
}

void WriteSeed(const std::filesystem::path& h5, const std::filesystem::path& out) {
  const hid_t f = H5Fopen(h5.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  std::ofstream o(out);
  H5Ovisit(f, H5_INDEX_NAME, H5_ITER_INC, DescribeObject, &o);
  H5Fclose(f);
}

[[maybe_unused]] layer::DepthMap SeedMap() {
  layer::DepthMap m;
  m.Resize(6, 5, true);
  m.material = "ti64";
  m.tool = "blade45";
  m.speed_mm_s = 50;
  for (std::size_t i = 0; i < m.size(); ++i) {
    m.depth_um[i] = 40.0f + static_cast<float>(i % 7) * 3.0f;
    m.sigma_um[i] = 2.0f;
  }
  m.mask[3] = 0;
  m.depth_um[3] = std::numeric_limits<float>::quiet_NaN();
  return m;
}

[[maybe_unused]] const xray::InversionTable& Table() {
  static const xray::BeamOptions beam = xray::BeamOptions::Default();
  static const xray::TransmissionModel model(beam, xray::MaterialLibrary().Get("ti64"));
  static const xray::InversionTable table(model, beam.max_depth_um, beam.table_step_um);
  return table;
}

[[maybe_unused]] dem::DemOptions RestartOptions() {
  dem::DemOptions o;
  o.surface_energy_j_m2 = 1e-4;
  return o;
}

void WriteSeeds(const std::filesystem::path& dir) {
  std::filesystem::create_directories(dir);
  const auto h5 = fuzz::ScratchDir() / "seed.h5";
#if defined(FUZZ_READER_DEPTH_MAP)
  layer::DepthMap m = SeedMap();
  layer::WriteDepthMap(m, h5);
  WriteSeed(h5, dir / "depth_map.txt");
  m.sigma_um.clear();
  layer::WriteDepthMap(m, h5);
  WriteSeed(h5, dir / "depth_map_no_sigma.txt");
#elif defined(FUZZ_READER_FRAMES)
  for (const bool two_darks : {false, true}) {
    xray::Hdf5FrameWriter w(h5);
    std::vector<std::uint16_t> frame(6 * 5);
    std::vector<std::string> roles = {"bare", "layer", "dark_before", "flat"};
    if (two_darks) roles.push_back("dark_after");
    double t = 1.0;
    for (const auto& role : roles) {
      w.BeginRole(role, 2, 5, 6, t);
      t += 1.0;
      const int level = role.rfind("dark", 0) == 0 ? 100 : role == "layer" ? 9000 : 20000;
      for (int i = 0; i < 2; ++i) {
        for (std::size_t k = 0; k < frame.size(); ++k)
          frame[k] =
              static_cast<std::uint16_t>(level + (k * 37 + static_cast<std::size_t>(i)) % 50);
        w.WriteFrame(i, frame.data());
      }
    }
    H5::Attribute g = w.file().createAttribute("gain_adc_per_photon", H5::PredType::IEEE_F64LE,
                                               H5::DataSpace(H5S_SCALAR));
    const double gain = 4.0;
    g.write(H5::PredType::NATIVE_DOUBLE, &gain);
    w.Commit();
    WriteSeed(h5, dir / (two_darks ? "frames_two_darks.txt" : "frames.txt"));
  }
#elif defined(FUZZ_READER_RESTART)
  dem::Particles p;
  const dem::DemOptions o = RestartOptions();
  for (int i = 0; i < 3; ++i) {
    p.Add(dem::Vec3(1e-4 * (i + 1), 1.5e-4, 0.6e-4 + 0.4e-4 * i), dem::Vec3::Zero(),
          2e-5 + 0.4e-5 * i, o.density_kg_m3);
  }
  dem::Box box;
  box.lo = dem::Vec3::Zero();
  box.hi = dem::Vec3(4e-4, 3e-4, 4e-4);
  box.periodic = {true, true, false};
  dem::Engine e(o, box, {dem::Plane{dem::Vec3(0, 0, 1), 0.0, dem::Vec3::Zero()}}, std::move(p));
  e.Run(50);
  e.WriteRestart(h5.string());
  WriteSeed(h5, dir / "restart.txt");
#elif defined(FUZZ_READER_TRANSMISSION)
  {
    H5::H5File f(h5.string(), H5F_ACC_TRUNC);
    hsize_t d[2] = {4, 5};
    std::vector<double> t(20), s(20, 0.01);
    for (std::size_t k = 0; k < t.size(); ++k) t[k] = 0.2 + 0.03 * static_cast<double>(k);
    f.createDataSet("transmission", H5::PredType::IEEE_F64LE, H5::DataSpace(2, d))
        .write(t.data(), H5::PredType::NATIVE_DOUBLE);
    f.createDataSet("sigma", H5::PredType::IEEE_F64LE, H5::DataSpace(2, d))
        .write(s.data(), H5::PredType::NATIVE_DOUBLE);
  }
  WriteSeed(h5, dir / "transmission.txt");
#endif
}

void ReadDescribed(const std::filesystem::path& path) {
#if defined(FUZZ_READER_DEPTH_MAP)
  const layer::DepthMap m = layer::ReadDepthMap(path);
  (void)layer::ComputeLayerStats(m);
#elif defined(FUZZ_READER_FRAMES)
  xray::IngestOptions o;
  o.bare = {path, "bare", std::nullopt};
  o.layer = {path, "layer", std::nullopt};
  o.dark_before = {path, "dark_before", std::nullopt};
  H5::H5File f = H5::H5File(path.string(), H5F_ACC_RDONLY);
  if (f.nameExists("dark_after")) o.dark_after = xray::FrameSpec{path, "dark_after", std::nullopt};
  if (f.nameExists("flat")) o.flat = xray::FrameSpec{path, "flat", std::nullopt};
  f.close();
  (void)xray::Ingest(o);
#elif defined(FUZZ_READER_RESTART)
  dem::Engine e = dem::Engine::ReadRestart(path.string(), RestartOptions());
  e.Run(2);
  (void)e.Diagnose();
#elif defined(FUZZ_READER_TRANSMISSION)
  layer::DepthMap m;
  (void)pipeline::InvertTransmissionFile(path, Table(), m);
#else
#error "define one FUZZ_READER_*"
#endif
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int* argc, char*** argv) {
  H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  H5::Exception::dontPrint();
  for (int i = 1; i < *argc; ++i) {
    const std::string a = (*argv)[i];
    if (a.rfind("-write_seeds=", 0) == 0) {
      WriteSeeds(a.substr(13));
      std::exit(0);
    }
  }
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  const auto path = fuzz::ScratchDir() / "input.h5";
  WriteDescribed(text, path);
  try {
    ReadDescribed(path);
  } catch (const InputError& e) {
    fuzz::Refused(e);
  }
  return 0;
}
