#pragma once
// Small helpers around the HDF5 C++ API: one place that turns HDF5 failures into InputError
// messages naming the file and dataset, typed attribute reads and writes, and atomic file
// writes (write to a temporary name, then rename, so an output is whole or absent).

#include <H5Cpp.h>

#include <filesystem>
#include <functional>
#include <optional>
#include <string>
#include <vector>

namespace spreadlab::h5 {

// Turns off HDF5's automatic error-stack printing (once per process).
void SilenceErrors();

// Opens an existing HDF5 file read-only; throws InputError naming the path if it is missing or
// not HDF5.
H5::H5File OpenForRead(const std::filesystem::path& path);

// An HDF5 file built in memory (the core driver, no backing store): libhdf5 never writes to
// disk itself, so a full disk or a read-only folder fails in WriteImage's checked writes, not
// inside libhdf5 (which crashes closing a file whose writes failed). `name` only labels it.
H5::H5File CreateInMemory(const std::string& name);
// Writes the in-memory file's bytes to `path` through a temporary file beside it, synced and
// renamed into place: the file is there whole or not at all. Throws InputError naming `path`.
void WriteImage(H5::H5File& file, const std::filesystem::path& path);
// The same for any bytes.
void WriteFileAtomically(const std::filesystem::path& path, const void* data, std::size_t size);
// Writes an HDF5 file atomically: `write` fills an in-memory file, which WriteImage then writes
// whole; on any exception nothing is written.
void WriteAtomically(const std::filesystem::path& path,
                     const std::function<void(H5::H5File&)>& write);

bool HasAttribute(const H5::H5Object& obj, const std::string& name);
// Typed attribute reads; a wrong type is an InputError that starts with `what` (file, dataset).
std::optional<double> ReadDoubleAttribute(const H5::H5Object& obj, const std::string& name,
                                          const std::string& what = "");
std::optional<std::string> ReadStringAttribute(const H5::H5Object& obj, const std::string& name,
                                               const std::string& what = "");
void WriteDoubleAttribute(H5::H5Object& obj, const std::string& name, double value);
void WriteStringAttribute(H5::H5Object& obj, const std::string& name, const std::string& value);

// Shape of a dataset; throws InputError naming file and dataset if it does not exist.
std::vector<hsize_t> DatasetShape(const H5::H5File& file, const std::string& dataset);

// Dataset creation properties without modification times (every dataset spreadlab writes uses
// them, so that the same data give the same file bytes), and a group created likewise.
H5::DSetCreatPropList Untimed();
H5::Group CreateGroup(H5::H5File& file, const std::string& name);

// Writes a float32 2-D dataset [ny][nx] (chunked and compressed lightly).
void WriteFloat2D(H5::H5File& file, const std::string& name, const float* data, hsize_t ny,
                  hsize_t nx);
void WriteUInt8_2D(H5::H5File& file, const std::string& name, const std::uint8_t* data, hsize_t ny,
                   hsize_t nx);

}  // namespace spreadlab::h5
