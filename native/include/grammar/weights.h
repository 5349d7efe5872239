// The weight file: named float32 tensors plus text metadata in one versioned, checksummed binary
// file, and the CRC-32 that guards it.
//
// Layout (little endian), version 1; a "string" is a u32 byte length then that many bytes (UTF-8,
// at most kMaxWeightStringBytes):
//
//   magic     8 bytes "GRMMWGHT"
//   version   u32 (kWeightFileVersion)
//   kind      string, non-empty: what the weights are for, e.g. "grammar-cvae"
//   metadata  u32 count, then count x (key string, value string); keys non-empty and unique
//   tensors   u32 count, then count x (name string, u32 rows, u32 cols,
//             rows * cols f32 in column-major order, Eigen's default); names non-empty and unique,
//             values finite
//   trailer   u32 CRC-32 (zlib / IEEE 802.3, as Python's zlib.crc32) of every byte before it
//
//   WeightFile w;
//   w.kind = "grammar-cvae";
//   w.metadata = {{"latent", "64"}};
//   w.tensors = {{"enc.w0", Eigen::MatrixXf::Random(256, 135)}};
//   write_weight_file("cvae.grmw", w);
//   read_weight_file("cvae.grmw").tensor("enc.w0")
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include <Eigen/Core>

namespace grammar {

constexpr std::uint32_t kWeightFileVersion = 1;
constexpr std::uint32_t kMaxWeightStringBytes = 16u << 20;  // kind, keys, values, names

// Throws FileError(source, 0, what): for the template below, which cannot include errors.h here.
[[noreturn]] void throw_file_error(const std::string& source, const std::string& what);

struct WeightFile {
  std::string kind;  // what the weights are for, e.g. "grammar-cvae"; non-empty
  std::vector<std::pair<std::string, std::string>> metadata;  // ordered key/value text; keys unique, non-empty
  std::vector<std::pair<std::string, Eigen::MatrixXf>> tensors;  // ordered; names unique, non-empty

  // Lookups that throw InvalidArgument naming the missing key/tensor and the file kind.
  const std::string& meta(const std::string& key) const;
  bool has_meta(const std::string& key) const;
  const Eigen::MatrixXf& tensor(const std::string& name) const;
  bool has_tensor(const std::string& name) const;

  // An architecture key: the metadata value of `key` as an integer in [lo, hi]. Throws FileError
  // naming `source`, the key and the value when it is missing, not an integer or out of range.
  int architecture_integer(const std::string& key, int lo, int hi, const std::string& source) const;
  // Each parameter's value (p->name, p->value: nn::Parameter of either scalar) from the tensor of its
  // name. Throws FileError naming `source` for a missing tensor or one of another shape.
  template <class Parameters>
  void read_parameters(const Parameters& params, const std::string& source) const;
};

template <class Parameters>
void WeightFile::read_parameters(const Parameters& params, const std::string& source) const {
  for (auto* p : params) {
    if (!has_tensor(p->name)) throw_file_error(source, "missing tensor '" + p->name + "'");
    const Eigen::MatrixXf& m = tensor(p->name);
    if (m.rows() != p->value.rows() || m.cols() != p->value.cols())
      throw_file_error(source, "tensor '" + p->name + "': expected " + std::to_string(p->value.rows()) + " x " +
                                   std::to_string(p->value.cols()) + ", got " + std::to_string(m.rows()) + " x " +
                                   std::to_string(m.cols()));
    p->value = m.cast<typename std::decay_t<decltype(p->value)>::Scalar>();
  }
}

// Writes atomically (to path + ".tmp", flushed to disk, then renamed over path), so a crash never
// leaves a half-written file at path. Throws InvalidArgument for an empty kind, empty or duplicate
// keys and names, text that is not UTF-8 or longer than kMaxWeightStringBytes, sizes over 2^32 - 1,
// or non-finite tensor values (nothing is written then); FileError when the file can't be written.
void write_weight_file(const std::string& path, const WeightFile& file);

// Reads and checks a weight file. Throws FileError (path, 0, what was wrong and at which byte) for:
// a missing or unreadable file, a wrong magic ("not a GraMMaR weight file"), a version newer than
// kWeightFileVersion, truncation, sizes that do not fit in the file (checked before allocating),
// anything the writer refuses (empty or duplicate names, non-UTF-8 text, non-finite values),
// a checksum mismatch, and bytes after the checksum.
WeightFile read_weight_file(const std::string& path);
// The same checks on a weight file's bytes held in memory; `path` names them in errors.
WeightFile parse_weight_file(const std::string& data, const std::string& path);

// CRC-32 with the zlib / IEEE 802.3 polynomial; pass a previous result as `crc` to continue it
// (crc32(b, nb, crc32(a, na)) == crc32 of a then b), as zlib.crc32(data, value) does.
std::uint32_t crc32(const void* data, std::size_t size, std::uint32_t crc = 0);

}  // namespace grammar
