#include "layer/depth_map.h"

#include "layer/enum_names.h"
#include "layer/error.h"
#include "layer/hdf5_util.h"

namespace spreadlab::layer {

namespace {
constexpr EnumNames<SpreadingAxis, 2> kAxisNames = {
    {{SpreadingAxis::kX, "x"}, {SpreadingAxis::kY, "y"}}};
constexpr EnumNames<LayerSource, 3> kSourceNames = {{{LayerSource::kMeasured, "measured"},
                                                     {LayerSource::kSynthetic, "synthetic"},
                                                     {LayerSource::kSimulated, "simulated"}}};
}  // namespace

std::string ToString(SpreadingAxis axis) { return NameOf(kAxisNames, axis); }

std::string ToString(LayerSource source) { return NameOf(kSourceNames, source); }

SpreadingAxis ParseSpreadingAxis(const std::string& text, const std::string& what) {
  if (const auto a = ValueNamed(kAxisNames, text)) return *a;
  throw InputError(what + ": spreading axis '" + text + "' is not " + NameList(kAxisNames));
}

LayerSource ParseLayerSource(const std::string& text, const std::string& what) {
  if (const auto s = ValueNamed(kSourceNames, text)) return *s;
  throw InputError(what + ": source '" + text + "' is not " + NameList(kSourceNames));
}

void DepthMap::Resize(int new_nx, int new_ny, bool with_sigma) {
  nx = new_nx;
  ny = new_ny;
  depth_um.assign(size(), 0.0f);
  mask.assign(size(), 1);
  if (with_sigma) {
    sigma_um.assign(size(), std::numeric_limits<float>::quiet_NaN());
  } else {
    sigma_um.clear();
  }
}

void DepthMap::CheckShape(const std::string& what) const {
  if (nx <= 0 || ny <= 0) throw InputError(what + ": empty depth map (nx or ny is 0)");
  if (depth_um.size() != size() || mask.size() != size() ||
      (!sigma_um.empty() && sigma_um.size() != size())) {
    throw InputError(what + ": depth, sigma and mask sizes do not match nx × ny");
  }
}

void WriteDepthMap(const DepthMap& map, const std::filesystem::path& path) {
  map.CheckShape(path.string());
  h5::WriteAtomically(path, [&](H5::H5File& file) {
    const auto ny = static_cast<hsize_t>(map.ny);
    const auto nx = static_cast<hsize_t>(map.nx);
    h5::WriteFloat2D(file, "depth", map.depth_um.data(), ny, nx);
    if (!map.sigma_um.empty()) h5::WriteFloat2D(file, "sigma", map.sigma_um.data(), ny, nx);
    h5::WriteUInt8_2D(file, "mask", map.mask.data(), ny, nx);
    H5::Group root = file.openGroup("/");
    h5::WriteDoubleAttribute(root, "pixel_um", map.pixel_um);
    h5::WriteDoubleAttribute(root, "nominal_um", map.nominal_um);
    h5::WriteStringAttribute(root, "spreading_axis", ToString(map.spreading_axis));
    h5::WriteStringAttribute(root, "material", map.material);
    h5::WriteStringAttribute(root, "source", ToString(map.source));
    h5::WriteStringAttribute(root, "tool", map.tool);
    h5::WriteDoubleAttribute(root, "speed_mm_s", map.speed_mm_s);
  });
}

namespace {

std::vector<float> ReadFloat2D(const H5::H5File& file, const std::string& name, int& ny, int& nx,
                               const std::string& what) {
  std::vector<hsize_t> dims = h5::DatasetShape(file, name);
  if (dims.size() != 2) {
    throw InputError(what + ": dataset /" + name + " has rank " + std::to_string(dims.size()) +
                     ", expected 2 ([ny][nx])");
  }
  H5::DataSet ds = file.openDataSet(name);
  if (ds.getTypeClass() != H5T_FLOAT && ds.getTypeClass() != H5T_INTEGER) {
    throw InputError(what + ": dataset /" + name + " is not numeric (expected float32)");
  }
  if (ny >= 0 && (static_cast<hsize_t>(ny) != dims[0] || static_cast<hsize_t>(nx) != dims[1])) {
    throw InputError(what + ": dataset /" + name + " is " + std::to_string(dims[0]) + "×" +
                     std::to_string(dims[1]) + " but /depth is " + std::to_string(ny) + "×" +
                     std::to_string(nx));
  }
  ny = static_cast<int>(dims[0]);
  nx = static_cast<int>(dims[1]);
  std::vector<float> out(dims[0] * dims[1]);
  if (!out.empty()) ds.read(out.data(), H5::PredType::NATIVE_FLOAT);
  return out;
}

template <typename T, typename Reader>
std::optional<T> Attr(const H5::H5File& file, const std::string& name, Reader reader,
                      const std::string& what) {
  H5::Group root = file.openGroup("/");
  if (auto v = reader(root, name, what)) return v;
  H5::DataSet ds = file.openDataSet("depth");
  return reader(ds, name, what);
}

}  // namespace

DepthMap ReadDepthMap(const std::filesystem::path& path) {
  const std::string what = "depth map '" + path.string() + "'";
  H5::H5File file = h5::OpenForRead(path);
  try {
    DepthMap map;
    int ny = -1, nx = -1;
    map.depth_um = ReadFloat2D(file, "depth", ny, nx, what);
    map.ny = ny;
    map.nx = nx;
    if (map.size() == 0) throw InputError(what + ": /depth is empty (0 pixels)");
    if (file.nameExists("sigma")) map.sigma_um = ReadFloat2D(file, "sigma", ny, nx, what);
    if (file.nameExists("mask")) {
      std::vector<hsize_t> dims = h5::DatasetShape(file, "mask");
      if (dims.size() != 2 || dims[0] != static_cast<hsize_t>(ny) ||
          dims[1] != static_cast<hsize_t>(nx)) {
        throw InputError(what + ": /mask does not have the shape of /depth");
      }
      map.mask.resize(map.size());
      file.openDataSet("mask").read(map.mask.data(), H5::PredType::NATIVE_UINT8);
    } else {
      map.mask.resize(map.size());
      for (std::size_t i = 0; i < map.size(); ++i) map.mask[i] = std::isfinite(map.depth_um[i]);
    }
    // A pixel is valid only if the mask says so and its depth is finite.
    for (std::size_t i = 0; i < map.size(); ++i) {
      if (!std::isfinite(map.depth_um[i])) map.mask[i] = 0;
      if (!map.mask[i]) map.depth_um[i] = std::numeric_limits<float>::quiet_NaN();
    }
    auto pixel = Attr<double>(file, "pixel_um", h5::ReadDoubleAttribute, what);
    if (!pixel || !(*pixel > 0 && *pixel < 1e5)) {
      throw InputError(what +
                       ": attribute pixel_um is missing or not in (0, 1e5) µm (add it, in µm)");
    }
    map.pixel_um = *pixel;
    if (auto v = Attr<double>(file, "nominal_um", h5::ReadDoubleAttribute, what))
      map.nominal_um = *v;
    if (auto v = Attr<std::string>(file, "spreading_axis", h5::ReadStringAttribute, what)) {
      map.spreading_axis = ParseSpreadingAxis(*v, what);
    }
    if (auto v = Attr<std::string>(file, "source", h5::ReadStringAttribute, what)) {
      map.source = ParseLayerSource(*v, what);
    }
    if (auto v = Attr<std::string>(file, "material", h5::ReadStringAttribute, what))
      map.material = *v;
    if (auto v = Attr<std::string>(file, "tool", h5::ReadStringAttribute, what)) map.tool = *v;
    if (auto v = Attr<double>(file, "speed_mm_s", h5::ReadDoubleAttribute, what))
      map.speed_mm_s = *v;
    return map;
  } catch (const H5::Exception& e) {
    throw InputError(what + ": " + e.getDetailMsg() + " (the file may be damaged)");
  }
}

}  // namespace spreadlab::layer
