#include "layer/hdf5_util.h"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <mutex>
#include <vector>

#include "layer/error.h"

namespace spreadlab::h5 {

void SilenceErrors() {
  static std::once_flag once;
  std::call_once(once, [] { H5::Exception::dontPrint(); });
}

H5::H5File OpenForRead(const std::filesystem::path& path) {
  SilenceErrors();
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) {
    throw InputError("file not found: '" + path.string() + "' (check the path)");
  }
  if (std::filesystem::is_directory(path, ec)) {
    throw InputError("'" + path.string() + "' is a folder, not an HDF5 file (give a file)");
  }
  if (H5Fis_hdf5(path.c_str()) <= 0) {
    throw InputError("'" + path.string() +
                     "' is not an HDF5 file or is truncated (regenerate or copy it again)");
  }
  try {
    return H5::H5File(path.string(), H5F_ACC_RDONLY);
  } catch (const H5::Exception& e) {
    throw InputError("cannot open HDF5 file '" + path.string() + "': " + e.getDetailMsg() +
                     " (check that it is complete and readable)");
  }
}

H5::H5File CreateInMemory(const std::string& name) {
  SilenceErrors();
  // No modification times in the file (root group included): the same data, the same bytes.
  H5::FileCreatPropList fcpl;
  H5Pset_obj_track_times(fcpl.getId(), false);
  H5::FileAccPropList fapl;
  H5Pset_fapl_core(fapl.getId(), 1 << 20, false);
  return H5::H5File(name, H5F_ACC_TRUNC, fcpl, fapl);
}

void WriteFileAtomically(const std::filesystem::path& path, const void* data, std::size_t size) {
  std::filesystem::path tmp = path;
  tmp += ".tmp" + std::to_string(::getpid());
  auto fail = [&](int err) {
    std::error_code ec;
    std::filesystem::remove(tmp, ec);
    throw InputError("cannot write '" + path.string() + "': " + std::strerror(err) +
                     " (check free space and that the folder is writable)");
  };
  std::error_code ec;
  if (path.has_parent_path()) std::filesystem::create_directories(path.parent_path(), ec);
  if (ec) fail(ec.value());
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) fail(errno);
  const char* p = static_cast<const char*>(data);
  std::size_t left = size;
  while (left > 0) {
    const ssize_t n = ::write(fd, p, left);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      const int err = n < 0 ? errno : ENOSPC;
      ::close(fd);
      fail(err);
    }
    p += n;
    left -= static_cast<std::size_t>(n);
  }
  if (::fsync(fd) != 0) {
    const int err = errno;
    ::close(fd);
    fail(err);
  }
  if (::close(fd) != 0) fail(errno);
  std::filesystem::rename(tmp, path, ec);
  if (ec) fail(ec.value());
}

void WriteImage(H5::H5File& file, const std::filesystem::path& path) {
  std::vector<unsigned char> image;
  try {
    file.flush(H5F_SCOPE_GLOBAL);
    const ssize_t n = H5Fget_file_image(file.getId(), nullptr, 0);
    if (n < 0) throw H5::FileIException("WriteImage", "H5Fget_file_image failed");
    image.resize(static_cast<std::size_t>(n));
    if (H5Fget_file_image(file.getId(), image.data(), image.size()) != n)
      throw H5::FileIException("WriteImage", "H5Fget_file_image failed");
    file.close();
  } catch (const H5::Exception& e) {
    throw InputError("cannot write '" + path.string() + "': " + e.getDetailMsg());
  }
  WriteFileAtomically(path, image.data(), image.size());
}

void WriteAtomically(const std::filesystem::path& path,
                     const std::function<void(H5::H5File&)>& write) {
  H5::H5File file;
  try {
    file = CreateInMemory(path.string());
    write(file);
  } catch (const H5::Exception& e) {
    throw InputError("cannot write '" + path.string() + "': " + e.getDetailMsg());
  }
  WriteImage(file, path);
}

bool HasAttribute(const H5::H5Object& obj, const std::string& name) { return obj.attrExists(name); }

std::optional<double> ReadDoubleAttribute(const H5::H5Object& obj, const std::string& name,
                                          const std::string& what) {
  if (!obj.attrExists(name)) return std::nullopt;
  const std::string where = what.empty() ? "" : what + ": ";
  H5::Attribute attr = obj.openAttribute(name);
  if (attr.getTypeClass() != H5T_FLOAT && attr.getTypeClass() != H5T_INTEGER) {
    throw InputError(where + "attribute '" + name + "' must be a number");
  }
  if (attr.getSpace().getSimpleExtentNpoints() != 1) {
    throw InputError(where + "attribute '" + name + "' must be a single number");
  }
  double v = 0;
  attr.read(H5::PredType::NATIVE_DOUBLE, &v);
  return v;
}

std::optional<std::string> ReadStringAttribute(const H5::H5Object& obj, const std::string& name,
                                               const std::string& what) {
  if (!obj.attrExists(name)) return std::nullopt;
  H5::Attribute attr = obj.openAttribute(name);
  if (attr.getTypeClass() != H5T_STRING) {
    throw InputError((what.empty() ? "" : what + ": ") + "attribute '" + name +
                     "' must be a string");
  }
  std::string s;
  attr.read(attr.getStrType(), s);
  while (!s.empty() && s.back() == '\0') s.pop_back();
  return s;
}

void WriteDoubleAttribute(H5::H5Object& obj, const std::string& name, double value) {
  if (obj.attrExists(name)) obj.removeAttr(name);
  H5::Attribute attr =
      obj.createAttribute(name, H5::PredType::NATIVE_DOUBLE, H5::DataSpace(H5S_SCALAR));
  attr.write(H5::PredType::NATIVE_DOUBLE, &value);
}

void WriteStringAttribute(H5::H5Object& obj, const std::string& name, const std::string& value) {
  if (obj.attrExists(name)) obj.removeAttr(name);
  H5::StrType type(H5::PredType::C_S1, value.empty() ? 1 : value.size());
  H5::Attribute attr = obj.createAttribute(name, type, H5::DataSpace(H5S_SCALAR));
  attr.write(type, value.empty() ? std::string(1, '\0') : value);
}

std::vector<hsize_t> DatasetShape(const H5::H5File& file, const std::string& dataset) {
  if (!file.nameExists(dataset)) {
    throw InputError("'" + file.getFileName() + "' has no dataset '" + dataset +
                     "' (name it with FILE:DATASET)");
  }
  H5::DataSet ds = file.openDataSet(dataset);
  H5::DataSpace space = ds.getSpace();
  int rank = space.getSimpleExtentNdims();
  std::vector<hsize_t> dims(static_cast<std::size_t>(rank));
  if (rank > 0) space.getSimpleExtentDims(dims.data());
  return dims;
}

H5::DSetCreatPropList Untimed() {
  H5::DSetCreatPropList plist;
  H5Pset_obj_track_times(plist.getId(), false);
  return plist;
}

H5::Group CreateGroup(H5::H5File& file, const std::string& name) {
  const hid_t gcpl = H5Pcreate(H5P_GROUP_CREATE);
  H5Pset_obj_track_times(gcpl, false);
  const hid_t g = H5Gcreate2(file.getId(), name.c_str(), H5P_DEFAULT, gcpl, H5P_DEFAULT);
  H5Pclose(gcpl);
  if (g < 0) throw H5::GroupIException("CreateGroup", "cannot create group " + name);
  H5::Group group(g);
  H5Gclose(g);  // the C++ object holds its own reference
  return group;
}

namespace {
void Write2D(H5::H5File& file, const std::string& name, const void* data, const H5::PredType& mem,
             const H5::PredType& disk, hsize_t ny, hsize_t nx) {
  hsize_t dims[2] = {ny, nx};
  H5::DataSpace space(2, dims);
  H5::DSetCreatPropList plist = Untimed();
  if (ny > 0 && nx > 0) {
    hsize_t chunk[2] = {std::min<hsize_t>(ny, 256), std::min<hsize_t>(nx, 256)};
    plist.setChunk(2, chunk);
    plist.setDeflate(1);
  }
  H5::DataSet ds = file.createDataSet(name, disk, space, plist);
  ds.write(data, mem);
}
}  // namespace

void WriteFloat2D(H5::H5File& file, const std::string& name, const float* data, hsize_t ny,
                  hsize_t nx) {
  Write2D(file, name, data, H5::PredType::NATIVE_FLOAT, H5::PredType::IEEE_F32LE, ny, nx);
}

void WriteUInt8_2D(H5::H5File& file, const std::string& name, const std::uint8_t* data, hsize_t ny,
                   hsize_t nx) {
  Write2D(file, name, data, H5::PredType::NATIVE_UINT8, H5::PredType::STD_U8LE, ny, nx);
}

}  // namespace spreadlab::h5
