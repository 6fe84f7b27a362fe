#include "xray/frames.h"

#include <unistd.h>

#include <fstream>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "layer/error.h"
#include "layer/hdf5_util.h"

namespace spreadlab::xray {

FrameSpec FrameSpec::Parse(const std::string& text) {
  FrameSpec s;
  const auto colon = text.rfind(':');
  if (colon != std::string::npos && colon + 1 < text.size() &&
      text.find('/', colon) == std::string::npos) {
    s.path = text.substr(0, colon);
    s.dataset = text.substr(colon + 1);
  } else {
    s.path = text;
  }
  return s;
}

namespace {

bool IsTiff(const std::filesystem::path& p) {
  std::string ext = p.extension().string();
  for (char& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return ext == ".tif" || ext == ".tiff";
}

void CheckRoi(const Roi& roi, int ny, int nx, const std::string& what) {
  if (roi.empty()) return;
  if (roi.x < 0 || roi.y < 0 || roi.w <= 0 || roi.h <= 0 || roi.x + roi.w > nx ||
      roi.y + roi.h > ny) {
    throw InputError(what + ": region of interest " + std::to_string(roi.x) + "," +
                     std::to_string(roi.y) + "," + std::to_string(roi.w) + "," +
                     std::to_string(roi.h) + " does not fit in " + std::to_string(nx) + "×" +
                     std::to_string(ny) + " frames (give x,y,w,h inside the frame)");
  }
}

class Hdf5Stack : public FrameStack {
 public:
  Hdf5Stack(const FrameSpec& spec, const std::string& role, const Roi& roi) {
    const std::string ds_name = spec.dataset.empty() ? role : spec.dataset;
    what_ = role + " frames '" + spec.path.string() + ":" + ds_name + "'";
    file_ = h5::OpenForRead(spec.path);
    try {
      std::vector<hsize_t> dims = h5::DatasetShape(file_, ds_name);
      if (dims.size() != 3) {
        throw InputError(what_ + ": rank " + std::to_string(dims.size()) +
                         ", expected 3 (n_frames, ny, nx)");
      }
      ds_ = file_.openDataSet(ds_name);
      if (ds_.getTypeClass() != H5T_INTEGER || ds_.getIntType().getSize() != 2 ||
          ds_.getIntType().getSign() != H5T_SGN_NONE) {
        throw InputError(what_ + ": data type is not uint16 (write the frames as unsigned 16-bit)");
      }
      frames_ = static_cast<int>(dims[0]);
      full_ny_ = static_cast<int>(dims[1]);
      full_nx_ = static_cast<int>(dims[2]);
      if (frames_ == 0 || full_ny_ == 0 || full_nx_ == 0) {
        throw InputError(what_ + ": empty stack (" + std::to_string(dims[0]) + "×" +
                         std::to_string(dims[1]) + "×" + std::to_string(dims[2]) + ")");
      }
      CheckRoi(roi, full_ny_, full_nx_, what_);
      roi_ = roi.empty() ? Roi{0, 0, full_nx_, full_ny_} : roi;
      nx_ = roi_.w;
      ny_ = roi_.h;
      time_s_ = spec.time_s ? spec.time_s : h5::ReadDoubleAttribute(ds_, "time_s", what_);
      H5::Group root = file_.openGroup("/");
      gain_ = h5::ReadDoubleAttribute(root, "gain_adc_per_photon", what_);
    } catch (const H5::Exception& e) {
      throw InputError(what_ + ": " + e.getDetailMsg() + " (the file may be damaged)");
    }
  }

  const std::uint16_t* Read(int i) override {
    frame_.resize(static_cast<std::size_t>(nx_) * ny_);
    std::uint16_t* out = frame_.data();
    try {
      hsize_t start[3] = {static_cast<hsize_t>(i), static_cast<hsize_t>(roi_.y),
                          static_cast<hsize_t>(roi_.x)};
      hsize_t count[3] = {1, static_cast<hsize_t>(ny_), static_cast<hsize_t>(nx_)};
      H5::DataSpace file_space = ds_.getSpace();
      file_space.selectHyperslab(H5S_SELECT_SET, count, start);
      hsize_t mem_dims[2] = {count[1], count[2]};
      H5::DataSpace mem_space(2, mem_dims);
      ds_.read(out, H5::PredType::NATIVE_UINT16, mem_space, file_space);
    } catch (const H5::Exception& e) {
      throw InputError(what_ + ": cannot read frame " + std::to_string(i) + ": " +
                       e.getDetailMsg() + " (the file may be truncated)");
    }
    return out;
  }

 private:
  H5::H5File file_;
  H5::DataSet ds_;
  std::vector<std::uint16_t> frame_;
  int full_nx_ = 0, full_ny_ = 0;
};

// Walks a classic TIFF's directory chain and checks that every directory and every strip or
// tile of image data lies inside the file, so that a truncated stack is refused instead of
// silently read short (the decoder only counts the pages that survive). Returns the number of
// directories. BigTIFF files are left to the decoder.
int CheckTiffStructure(const std::filesystem::path& path, const std::string& what) {
  std::ifstream in(path, std::ios::binary);
  const auto size = static_cast<std::uint64_t>(std::filesystem::file_size(path));
  unsigned char head[8];
  if (!in.read(reinterpret_cast<char*>(head), 8)) {
    throw InputError(what + ": too short for a TIFF (truncated?)");
  }
  const bool le = head[0] == 'I' && head[1] == 'I';
  if (!le && !(head[0] == 'M' && head[1] == 'M')) throw InputError(what + ": not a TIFF file");
  auto u16 = [le](const unsigned char* p) {
    return static_cast<std::uint32_t>(le ? p[0] | p[1] << 8 : p[0] << 8 | p[1]);
  };
  auto u32 = [le](const unsigned char* p) {
    return le ? static_cast<std::uint32_t>(p[0] | p[1] << 8 | p[2] << 16) |
                    static_cast<std::uint32_t>(p[3]) << 24
              : static_cast<std::uint32_t>(p[3] | p[2] << 8 | p[1] << 16) |
                    static_cast<std::uint32_t>(p[0]) << 24;
  };
  if (u16(head + 2) == 43) return -1;  // BigTIFF
  if (u16(head + 2) != 42) throw InputError(what + ": not a TIFF file (bad magic number)");
  const std::string truncated = ": truncated (its data ends before page ";
  std::uint64_t ifd = u32(head + 4);
  int pages = 0;
  std::vector<unsigned char> buf;
  while (ifd != 0) {
    if (pages > 1000000) throw InputError(what + ": directory chain does not end (damaged file)");
    unsigned char cnt[2];
    if (ifd + 2 > size)
      throw InputError(what + truncated + std::to_string(pages + 1) + "; copy it again)");
    in.seekg(static_cast<std::streamoff>(ifd));
    in.read(reinterpret_cast<char*>(cnt), 2);
    const std::uint32_t n = u16(cnt);
    if (ifd + 2 + 12ull * n + 4 > size) {
      throw InputError(what + truncated + std::to_string(pages + 1) + "; copy it again)");
    }
    buf.resize(12ull * n + 4);
    in.read(reinterpret_cast<char*>(buf.data()), static_cast<std::streamsize>(buf.size()));
    // Image data: offsets (273 strips, 324 tiles) and byte counts (279, 325).
    std::vector<std::uint64_t> offsets, counts;
    for (std::uint32_t e = 0; e < n; ++e) {
      const unsigned char* p = buf.data() + 12ull * e;
      const std::uint32_t tag = u16(p), type = u16(p + 2), count = u32(p + 4);
      if (tag != 273 && tag != 279 && tag != 324 && tag != 325) continue;
      const std::uint32_t width = type == 3 ? 2 : 4;  // SHORT or LONG
      const std::uint64_t bytes = static_cast<std::uint64_t>(count) * width;
      // Values that do not fit in the entry lie elsewhere in the file: checked before anything
      // is allocated for them (a damaged count would ask for gigabytes).
      if (bytes > 4 && u32(p + 8) + bytes > size) {
        throw InputError(what + truncated + std::to_string(pages + 1) + "; copy it again)");
      }
      std::vector<unsigned char> values(bytes);
      if (values.size() <= 4) {
        std::copy(p + 8, p + 8 + values.size(), values.begin());
      } else {
        const std::uint64_t at = u32(p + 8);
        const auto here = in.tellg();
        in.seekg(static_cast<std::streamoff>(at));
        in.read(reinterpret_cast<char*>(values.data()),
                static_cast<std::streamsize>(values.size()));
        in.seekg(here);
      }
      auto& dst = (tag == 273 || tag == 324) ? offsets : counts;
      for (std::uint32_t k = 0; k < count; ++k) {
        dst.push_back(width == 2 ? u16(values.data() + 2ull * k) : u32(values.data() + 4ull * k));
      }
    }
    for (std::size_t k = 0; k < std::min(offsets.size(), counts.size()); ++k) {
      if (offsets[k] + counts[k] > size) {
        throw InputError(what + truncated + std::to_string(pages + 1) + "; copy it again)");
      }
    }
    ++pages;
    ifd = u32(buf.data() + 12ull * n);
  }
  return pages;
}

class TiffStack : public FrameStack {
 public:
  TiffStack(const FrameSpec& spec, const std::string& role, const Roi& roi) : path_(spec.path) {
    what_ = role + " frames '" + spec.path.string() + "'";
    std::error_code ec;
    if (!std::filesystem::exists(spec.path, ec)) {
      throw InputError("file not found: '" + spec.path.string() + "' (check the path)");
    }
    if (std::filesystem::file_size(spec.path, ec) < 8) {
      throw InputError(what_ + ": file is empty or truncated (regenerate or copy it again)");
    }
    const int directories = CheckTiffStructure(spec.path, what_);
    try {
      frames_ = static_cast<int>(cv::imcount(spec.path.string(), cv::IMREAD_ANYDEPTH));
    } catch (const cv::Exception& e) {
      throw InputError(what_ + ": not a readable TIFF (" + e.msg + ")");
    }
    if (frames_ <= 0) throw InputError(what_ + ": no pages (not a TIFF, or truncated)");
    if (directories >= 0 && directories != frames_) {
      throw InputError(what_ + ": " + std::to_string(directories) + " directories but " +
                       std::to_string(frames_) + " readable pages (damaged file)");
    }
    cv::Mat first = ReadPage(0);
    full_ny_ = first.rows;
    full_nx_ = first.cols;
    CheckRoi(roi, full_ny_, full_nx_, what_);
    roi_ = roi.empty() ? Roi{0, 0, full_nx_, full_ny_} : roi;
    nx_ = roi_.w;
    ny_ = roi_.h;
    time_s_ = spec.time_s;
  }

  const std::uint16_t* Read(int i) override {
    page_.release();  // never two decoded pages at once
    page_ = ReadPage(i);
    if (page_.rows != full_ny_ || page_.cols != full_nx_) {
      throw InputError(what_ + ": page " + std::to_string(i) + " is " + std::to_string(page_.cols) +
                       "×" + std::to_string(page_.rows) + ", page 0 is " +
                       std::to_string(full_nx_) + "×" + std::to_string(full_ny_) +
                       " (all pages must have one size)");
    }
    if (roi_.x == 0 && roi_.y == 0 && nx_ == full_nx_ && ny_ == full_ny_ && page_.isContinuous()) {
      return page_.ptr<std::uint16_t>(0);
    }
    crop_.resize(static_cast<std::size_t>(nx_) * ny_);
    for (int y = 0; y < ny_; ++y) {
      const std::uint16_t* row = page_.ptr<std::uint16_t>(roi_.y + y) + roi_.x;
      std::copy(row, row + nx_, crop_.data() + static_cast<std::size_t>(y) * nx_);
    }
    return crop_.data();
  }

 private:
  cv::Mat ReadPage(int i) {
    std::vector<cv::Mat> pages;
    bool ok = false;
    try {
      ok = cv::imreadmulti(path_.string(), pages, i, 1, cv::IMREAD_ANYDEPTH);
    } catch (const cv::Exception& e) {
      throw InputError(what_ + ": cannot read page " + std::to_string(i) + " (" + e.msg + ")");
    }
    if (!ok || pages.empty() || pages[0].empty()) {
      throw InputError(what_ + ": cannot read page " + std::to_string(i) +
                       " (not a TIFF, or truncated)");
    }
    if (pages[0].type() != CV_16UC1) {
      throw InputError(what_ + ": page " + std::to_string(i) +
                       " is not 16-bit grayscale (write unsigned 16-bit single-channel pages)");
    }
    return pages[0];
  }

  std::filesystem::path path_;
  cv::Mat page_;
  std::vector<std::uint16_t> crop_;
  int full_nx_ = 0, full_ny_ = 0;
};

}  // namespace

std::unique_ptr<FrameStack> FrameStack::Open(const FrameSpec& spec, const std::string& role,
                                             const Roi& roi) {
  if (IsTiff(spec.path)) return std::make_unique<TiffStack>(spec, role, roi);
  return std::make_unique<Hdf5Stack>(spec, role, roi);
}

Hdf5FrameWriter::Hdf5FrameWriter(const std::filesystem::path& path) : path_(path) {
  try {
    file_ = h5::CreateInMemory(path.string());  // written to disk whole by Commit
  } catch (const H5::Exception& e) {
    throw InputError("cannot create '" + path.string() + "': " + e.getDetailMsg());
  }
}

Hdf5FrameWriter::~Hdf5FrameWriter() {
  if (!committed_) {
    try {
      current_.close();
      file_.close();
    } catch (...) {
    }
  }
}

void Hdf5FrameWriter::BeginRole(const std::string& role, int frames, int ny, int nx,
                                double time_s) {
  hsize_t dims[3] = {static_cast<hsize_t>(frames), static_cast<hsize_t>(ny),
                     static_cast<hsize_t>(nx)};
  H5::DataSpace space(3, dims);
  H5::DSetCreatPropList plist = h5::Untimed();
  hsize_t chunk[3] = {1, static_cast<hsize_t>(ny), static_cast<hsize_t>(nx)};
  plist.setChunk(3, chunk);
  current_ = file_.createDataSet(role, H5::PredType::STD_U16LE, space, plist);
  h5::WriteDoubleAttribute(current_, "time_s", time_s);
  ny_ = ny;
  nx_ = nx;
}

void Hdf5FrameWriter::WriteFrame(int i, const std::uint16_t* data) {
  hsize_t start[3] = {static_cast<hsize_t>(i), 0, 0};
  hsize_t count[3] = {1, static_cast<hsize_t>(ny_), static_cast<hsize_t>(nx_)};
  H5::DataSpace fs = current_.getSpace();
  fs.selectHyperslab(H5S_SELECT_SET, count, start);
  hsize_t mem_dims[2] = {count[1], count[2]};
  H5::DataSpace ms(2, mem_dims);
  current_.write(data, H5::PredType::NATIVE_UINT16, ms, fs);
}

void Hdf5FrameWriter::Commit() {
  current_.close();
  h5::WriteImage(file_, path_);
  committed_ = true;
}

void WriteTiffStack(const std::filesystem::path& path,
                    const std::vector<std::vector<std::uint16_t>>& frames, int ny, int nx) {
  std::vector<cv::Mat> pages;
  pages.reserve(frames.size());
  for (const auto& f : frames) {
    pages.emplace_back(ny, nx, CV_16UC1, const_cast<std::uint16_t*>(f.data()));
  }
  std::filesystem::path tmp = path;
  tmp += ".tmp.tif";
  if (!cv::imwritemulti(tmp.string(), pages)) {
    throw InputError("cannot write TIFF stack '" + path.string() + "' (check the folder)");
  }
  std::filesystem::rename(tmp, path);
}

}  // namespace spreadlab::xray
