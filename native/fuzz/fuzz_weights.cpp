// libFuzzer target for the weight-file reader: any bytes either read as a weight file that
// keeps the format's rules or are refused with grammar::FileError. Each input is tried twice:
// as it is, and with its last 4 bytes replaced by the right CRC-32, so that the checks made only
// after the checksum (text, names, finite values) are reached too.
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <string>
#include <unordered_set>

#include "grammar/errors.h"
#include "grammar/weights.h"

namespace {

void require(bool ok) {
  if (!ok) std::abort();
}

void parse(const std::string& bytes) {
  grammar::WeightFile f;
  try {
    f = grammar::parse_weight_file(bytes, "fuzz.grmw");
  } catch (const grammar::FileError&) {
    return;  // refused, as documented
  }
  require(!f.kind.empty());
  std::unordered_set<std::string> names;
  for (const auto& [name, m] : f.tensors) {
    require(!name.empty() && names.insert(name).second);
    // Over the values, not Eigen's rows and columns: 0 x 4e9 is a valid, empty tensor.
    require(std::all_of(m.data(), m.data() + m.size(), [](float v) { return std::isfinite(v); }));
  }
  for (const auto& [key, value] : f.metadata) require(f.meta(key) == value);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  std::string bytes(reinterpret_cast<const char*>(data), size);
  parse(bytes);
  if (size >= 4) {
    const std::uint32_t crc = grammar::crc32(bytes.data(), size - 4);
    for (int k = 0; k < 4; ++k) bytes[size - 4 + k] = static_cast<char>((crc >> (8 * k)) & 0xFFu);
    parse(bytes);
  }
  return 0;
}
