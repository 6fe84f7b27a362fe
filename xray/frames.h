#pragma once
// Detector frame stacks: read one frame at a time (never the whole stack) from an HDF5 dataset
// (n_frames, ny, nx) uint16 with attribute time_s, or from a multi-page 16-bit TIFF (one file
// per role; its time comes from the command line). Writers for synthetic stacks in both formats.
// Every file or shape problem is an InputError naming the file, dataset and the fix.

#include <H5Cpp.h>

#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace spreadlab::xray {

// Where a role's frames are: a file and, for HDF5, a dataset (defaults to the role name).
struct FrameSpec {
  std::filesystem::path path;
  std::string dataset;           // HDF5 dataset; empty = the role name
  std::optional<double> time_s;  // acquisition time override (required for TIFF if used)

  // Parses "FILE[:DATASET]".
  static FrameSpec Parse(const std::string& text);
};

// Region of interest in pixels; w = h = 0 means the whole frame.
struct Roi {
  int x = 0, y = 0, w = 0, h = 0;
  bool empty() const { return w == 0 && h == 0; }
};

class FrameStack {
 public:
  virtual ~FrameStack() = default;
  // Opens `spec` for `role` ("bare", "layer", "dark_before", …), cropped to `roi`.
  static std::unique_ptr<FrameStack> Open(const FrameSpec& spec, const std::string& role,
                                          const Roi& roi);

  int frames() const { return frames_; }
  int nx() const { return nx_; }  // after the ROI
  int ny() const { return ny_; }
  std::optional<double> time_s() const { return time_s_; }
  // The gain attribute of the file's root, if any (ADC per absorbed photon).
  std::optional<double> gain_adc_per_photon() const { return gain_; }
  const std::string& what() const { return what_; }
  // Reads frame i (0-based) and returns its ny*nx pixels (cropped, row-major), valid until the
  // next call. The stack holds one frame at a time.
  virtual const std::uint16_t* Read(int i) = 0;

 protected:
  int frames_ = 0, nx_ = 0, ny_ = 0;
  std::optional<double> time_s_;
  std::optional<double> gain_;
  std::string what_;  // "bare frames 'f.h5:bare'"
  Roi roi_;
};

// Writes an HDF5 frame file, one role dataset at a time, one frame at a time.
class Hdf5FrameWriter {
 public:
  // Builds the file in memory (h5::CreateInMemory); Commit writes it to `path` whole.
  explicit Hdf5FrameWriter(const std::filesystem::path& path);
  ~Hdf5FrameWriter();
  void BeginRole(const std::string& role, int frames, int ny, int nx, double time_s);
  void WriteFrame(int i, const std::uint16_t* data);
  H5::H5File& file() { return file_; }
  void Commit();

 private:
  std::filesystem::path path_;
  H5::H5File file_;
  H5::DataSet current_;
  int ny_ = 0, nx_ = 0;
  bool committed_ = false;
};

// Writes one multi-page 16-bit TIFF per role (pages collected, then written).
void WriteTiffStack(const std::filesystem::path& path,
                    const std::vector<std::vector<std::uint16_t>>& frames, int ny, int nx);

}  // namespace spreadlab::xray
