// The weight file (write_weight_file, read_weight_file), its lookups and the CRC-32 that guards it.
#include "grammar/weights.h"

#include <array>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <string_view>
#include <system_error>
#include <unordered_set>

#include <sys/stat.h>  // POSIX: mkstemp, fchmod, fsync for the atomic write
#include <unistd.h>

#include "grammar/errors.h"

namespace grammar {
namespace {

constexpr char kMagic[8] = {'G', 'R', 'M', 'M', 'W', 'G', 'H', 'T'};
constexpr std::size_t kHeaderBytes = sizeof kMagic + 4;  // magic, version
constexpr std::size_t kTrailerBytes = 4;
constexpr std::size_t kMinMetadataBytes = 8;  // two empty strings
constexpr std::size_t kMinTensorBytes = 12;   // empty name, rows, cols
constexpr std::size_t kMaxNamesListed = 8;
constexpr std::size_t kMaxQuotedBytes = 60;

constexpr std::array<std::uint32_t, 256> make_crc_table() {
  std::array<std::uint32_t, 256> table{};
  for (std::uint32_t i = 0; i < 256; ++i) {
    std::uint32_t c = i;
    for (int k = 0; k < 8; ++k) c = (c & 1u) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
    table[i] = c;
  }
  return table;
}
constexpr std::array<std::uint32_t, 256> kCrcTable = make_crc_table();

bool is_utf8(std::string_view s) {
  std::size_t i = 0;
  while (i < s.size()) {
    const unsigned char c = static_cast<unsigned char>(s[i]);
    std::size_t n;
    std::uint32_t cp;
    if (c < 0x80) {
      ++i;
      continue;
    } else if (c >= 0xC2 && c <= 0xDF) {
      n = 1, cp = c & 0x1Fu;
    } else if (c >= 0xE0 && c <= 0xEF) {
      n = 2, cp = c & 0x0Fu;
    } else if (c >= 0xF0 && c <= 0xF4) {
      n = 3, cp = c & 0x07u;
    } else {
      return false;
    }
    if (s.size() - i <= n) return false;
    for (std::size_t k = 1; k <= n; ++k) {
      const unsigned char d = static_cast<unsigned char>(s[i + k]);
      if ((d & 0xC0u) != 0x80u) return false;
      cp = (cp << 6) | (d & 0x3Fu);
    }
    if ((n == 2 && cp < 0x800) || (n == 3 && cp < 0x10000) || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF))
      return false;  // overlong, out of range, or a surrogate
    i += n + 1;
  }
  return true;
}

// Text as messages show it: quoted, control bytes (and all non-ASCII bytes unless the text is
// UTF-8) escaped, long text shortened.
std::string shown(std::string_view s) {
  const bool utf8 = is_utf8(s);
  std::string out = "'";
  for (std::size_t i = 0; i < s.size() && i < kMaxQuotedBytes; ++i) {
    const unsigned char c = static_cast<unsigned char>(s[i]);
    if ((c >= 0x20 && c < 0x7f && c != '\\') || (utf8 && c >= 0x80)) {
      out += static_cast<char>(c);
    } else {
      char hex[8];
      std::snprintf(hex, sizeof hex, "\\x%02x", c);
      out += hex;
    }
  }
  if (s.size() > kMaxQuotedBytes) {
    if (utf8) {  // do not end inside a multi-byte character
      while (out.size() > 1 && (static_cast<unsigned char>(out.back()) & 0xC0u) == 0x80u) out.pop_back();
      if (out.size() > 1 && static_cast<unsigned char>(out.back()) >= 0xC0u) out.pop_back();
    }
    out += "...";
  }
  return out + "'";
}

template <class Value>
std::string names_list(const std::vector<std::pair<std::string, Value>>& entries) {
  if (entries.empty()) return "none";
  std::string out = std::to_string(entries.size()) + ": ";
  for (std::size_t i = 0; i < entries.size() && i < kMaxNamesListed; ++i)
    out += (i ? ", " : "") + shown(entries[i].first);
  if (entries.size() > kMaxNamesListed) out += ", ...";
  return out;
}

// What is wrong with one piece of text, or "".
std::string text_problem(std::string_view s, const std::string& what, bool may_be_empty) {
  if (s.empty() && !may_be_empty) return what + " is empty";
  if (s.size() > kMaxWeightStringBytes)
    return what + " is " + std::to_string(s.size()) + " bytes long, over the limit of " +
           std::to_string(kMaxWeightStringBytes) + " bytes";
  if (!is_utf8(s)) return what + " " + shown(s) + " is not UTF-8 text";
  return "";
}

// What is wrong with a weight file's contents (the rules both the writer and the reader enforce), or "".
std::string contents_problem(const WeightFile& f) {
  std::string p = text_problem(f.kind, "the kind", false);
  if (!p.empty()) return p;
  std::unordered_set<std::string_view> seen;
  for (std::size_t i = 0; i < f.metadata.size(); ++i) {
    const auto& [key, value] = f.metadata[i];
    p = text_problem(key, "metadata key " + std::to_string(i), false);
    if (p.empty()) p = text_problem(value, "the value of metadata key " + shown(key), true);
    if (p.empty() && !seen.insert(key).second) p = "metadata key " + shown(key) + " appears more than once";
    if (!p.empty()) return p;
  }
  seen.clear();
  for (std::size_t i = 0; i < f.tensors.size(); ++i) {
    const auto& [name, m] = f.tensors[i];
    p = text_problem(name, "the name of tensor " + std::to_string(i), false);
    if (p.empty() && !seen.insert(name).second) p = "tensor name " + shown(name) + " appears more than once";
    if (!p.empty()) return p;
    const float* v = m.data();
    for (Eigen::Index k = 0; k < m.size(); ++k) {
      if (!std::isfinite(v[k])) {
        return "tensor " + shown(name) + " (" + std::to_string(m.rows()) + " x " + std::to_string(m.cols()) +
               ") holds " + (std::isnan(v[k]) ? "NaN" : "an infinite value") + " at row " +
               std::to_string(k % m.rows()) + ", column " + std::to_string(k / m.rows());
      }
    }
  }
  return "";
}

void put_u32(std::string& out, std::uint32_t v) {
  const char b[4] = {static_cast<char>(v & 0xFFu), static_cast<char>((v >> 8) & 0xFFu),
                     static_cast<char>((v >> 16) & 0xFFu), static_cast<char>((v >> 24) & 0xFFu)};
  out.append(b, 4);
}

void put_string(std::string& out, const std::string& s) {
  put_u32(out, static_cast<std::uint32_t>(s.size()));
  out += s;
}

std::uint32_t get_u32(const char* p) {
  const auto* b = reinterpret_cast<const unsigned char*>(p);
  return static_cast<std::uint32_t>(b[0]) | static_cast<std::uint32_t>(b[1]) << 8 |
         static_cast<std::uint32_t>(b[2]) << 16 | static_cast<std::uint32_t>(b[3]) << 24;
}

std::string bytes(std::size_t n) { return std::to_string(n) + (n == 1 ? " byte" : " bytes"); }

std::string error_text(int err) { return std::strerror(err); }

std::string serialize(const WeightFile& f) {
  std::size_t size = kHeaderBytes + 4 + f.kind.size() + 8 + kTrailerBytes;
  for (const auto& [k, v] : f.metadata) size += 8 + k.size() + v.size();
  for (const auto& [n, m] : f.tensors) size += kMinTensorBytes + n.size() + 4 * static_cast<std::size_t>(m.size());
  std::string out;
  out.reserve(size);
  out.append(kMagic, sizeof kMagic);
  put_u32(out, kWeightFileVersion);
  put_string(out, f.kind);
  put_u32(out, static_cast<std::uint32_t>(f.metadata.size()));
  for (const auto& [k, v] : f.metadata) {
    put_string(out, k);
    put_string(out, v);
  }
  put_u32(out, static_cast<std::uint32_t>(f.tensors.size()));
  for (const auto& [n, m] : f.tensors) {
    put_string(out, n);
    put_u32(out, static_cast<std::uint32_t>(m.rows()));
    put_u32(out, static_cast<std::uint32_t>(m.cols()));
    const float* v = m.data();  // column-major
    for (Eigen::Index i = 0; i < m.size(); ++i) {
      std::uint32_t bits;
      std::memcpy(&bits, v + i, 4);
      put_u32(out, bits);
    }
  }
  put_u32(out, crc32(out.data(), out.size()));
  return out;
}

// Writes bytes to a new file of a unique name beside `path` (path.XXXXXX, so that two writers of
// the same file never share one) and flushes them to disk; sets *tmp to its name; returns errno, or 0.
int write_and_sync(const std::string& path, const std::string& bytes, std::string* tmp) {
  std::string name = path + ".XXXXXX";
  const int fd = ::mkstemp(name.data());
  if (fd < 0) return errno ? errno : EIO;
  *tmp = name;
  int err = 0;
  for (std::size_t done = 0; !err && done < bytes.size();) {
    const ssize_t n = ::write(fd, bytes.data() + done, bytes.size() - done);
    if (n < 0 && errno != EINTR) err = errno ? errno : EIO;
    if (n > 0) done += static_cast<std::size_t>(n);
  }
  if (!err && ::fchmod(fd, 0644) != 0) err = errno ? errno : EIO;  // mkstemp's 0600 would hide it
  if (!err && ::fsync(fd) != 0) err = errno ? errno : EIO;
  if (::close(fd) != 0 && !err) err = errno ? errno : EIO;
  return err;
}

// The whole file, or FileError.
std::string read_all(const std::string& path) {
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (!f) throw FileError(path, 0, "cannot open: " + error_text(errno));
  std::string data;
  std::error_code ec;
  const auto hint = std::filesystem::file_size(path, ec);
  if (!ec && hint < (std::uintmax_t{1} << 40)) data.reserve(static_cast<std::size_t>(hint));
  char buf[1 << 16];
  std::size_t n;
  while ((n = std::fread(buf, 1, sizeof buf, f)) > 0) data.append(buf, n);
  const bool failed = std::ferror(f) != 0;
  const int err = errno;
  std::fclose(f);
  if (failed) throw FileError(path, 0, "cannot read: " + error_text(err ? err : EIO));
  return data;
}

// Walks the bytes before the trailer, checking every size against what is left before allocating.
class Parser {
 public:
  Parser(const std::string& path, std::string_view data, std::size_t end) : path_(path), data_(data), end_(end) {}

  std::size_t at() const { return at_; }
  std::size_t left() const { return end_ - at_; }

  [[noreturn]] void fail(const std::string& what) const {
    std::string msg = what + " (at byte " + std::to_string(at_) + " of " + std::to_string(data_.size()) + ")";
    if (data_.size() >= kTrailerBytes &&
        crc32(data_.data(), data_.size() - kTrailerBytes) != get_u32(data_.data() + data_.size() - kTrailerBytes))
      msg += "; the checksum does not match either: the file is truncated or corrupt";
    throw FileError(path_, 0, msg);
  }

  std::uint32_t u32(const char* what) {
    if (left() < 4) fail(std::string("the file ends inside ") + what + ", before the checksum");
    const std::uint32_t v = get_u32(data_.data() + at_);
    at_ += 4;
    return v;
  }

  std::string string(const std::string& what) {
    const std::uint32_t n = u32(("the length of " + what).c_str());
    if (n > kMaxWeightStringBytes)
      fail(what + " declares " + std::to_string(n) + " bytes, over the limit of " +
           std::to_string(kMaxWeightStringBytes));
    if (n > left())
      fail(what + " declares " + std::to_string(n) + " bytes but only " + std::to_string(left()) +
           " are left before the checksum");
    std::string s(data_.substr(at_, n));
    at_ += n;
    return s;
  }

  // A count of entries each at least `min_bytes` long.
  std::uint32_t count(const char* what, std::size_t min_bytes) {
    const std::uint32_t n = u32(what);
    if (n > left() / min_bytes)
      fail(std::string("the file declares ") + std::to_string(n) + " " + what + " but only " +
           std::to_string(left()) + " bytes are left, room for at most " + std::to_string(left() / min_bytes));
    return n;
  }

  Eigen::MatrixXf matrix(const std::string& name) {
    const std::uint32_t rows = u32(("the rows of tensor " + shown(name)).c_str());
    const std::uint32_t cols = u32(("the columns of tensor " + shown(name)).c_str());
    const std::uint64_t values = std::uint64_t{rows} * cols;
    if (values > left() / 4)
      fail("tensor " + shown(name) + " declares " + std::to_string(rows) + " x " + std::to_string(cols) +
           " values but only " + std::to_string(left()) + " bytes are left before the checksum");
    Eigen::MatrixXf m(static_cast<Eigen::Index>(rows), static_cast<Eigen::Index>(cols));
    float* v = m.data();
    const char* p = data_.data() + at_;
    for (std::uint64_t i = 0; i < values; ++i) {
      const std::uint32_t bits = get_u32(p + 4 * i);
      std::memcpy(v + i, &bits, 4);
    }
    at_ += static_cast<std::size_t>(4 * values);
    return m;
  }

 private:
  const std::string& path_;
  std::string_view data_;
  std::size_t end_;
  std::size_t at_ = kHeaderBytes;
};

}  // namespace

std::uint32_t crc32(const void* data, std::size_t size, std::uint32_t crc) {
  const auto* p = static_cast<const unsigned char*>(data);
  crc = ~crc;
  for (std::size_t i = 0; i < size; ++i) crc = kCrcTable[(crc ^ p[i]) & 0xFFu] ^ (crc >> 8);
  return ~crc;
}

const std::string& WeightFile::meta(const std::string& key) const {
  for (const auto& [k, v] : metadata)
    if (k == key) return v;
  throw InvalidArgument("the " + shown(kind) + " weight file has no metadata key " + shown(key) + " (it has " +
                        names_list(metadata) + ")");
}

void throw_file_error(const std::string& source, const std::string& what) { throw FileError(source, 0, what); }

int WeightFile::architecture_integer(const std::string& key, int lo, int hi, const std::string& source) const {
  if (!has_meta(key)) throw FileError(source, 0, "missing architecture key '" + key + "'");
  const std::string& s = meta(key);
  char* end = nullptr;
  const long v = std::strtol(s.c_str(), &end, 10);
  if (s.empty() || *end != '\0' || v < lo || v > hi)
    throw FileError(source, 0, "architecture key '" + key + "': expected an integer in [" + std::to_string(lo) + ", " +
                                   std::to_string(hi) + "], got '" + s + "'");
  return static_cast<int>(v);
}

bool WeightFile::has_meta(const std::string& key) const {
  for (const auto& entry : metadata)
    if (entry.first == key) return true;
  return false;
}

const Eigen::MatrixXf& WeightFile::tensor(const std::string& name) const {
  for (const auto& [n, m] : tensors)
    if (n == name) return m;
  throw InvalidArgument("the " + shown(kind) + " weight file has no tensor " + shown(name) + " (it has " +
                        names_list(tensors) + ")");
}

bool WeightFile::has_tensor(const std::string& name) const {
  for (const auto& entry : tensors)
    if (entry.first == name) return true;
  return false;
}

void write_weight_file(const std::string& path, const WeightFile& file) {
  constexpr std::size_t kMaxU32 = 0xFFFFFFFFu;
  if (file.metadata.size() > kMaxU32 || file.tensors.size() > kMaxU32)
    throw InvalidArgument("write_weight_file " + path + ": more than 2^32 - 1 metadata entries or tensors");
  for (const auto& [name, m] : file.tensors) {
    if (static_cast<std::uint64_t>(m.rows()) > kMaxU32 || static_cast<std::uint64_t>(m.cols()) > kMaxU32)
      throw InvalidArgument("write_weight_file " + path + ": tensor " + shown(name) + " is " +
                            std::to_string(m.rows()) + " x " + std::to_string(m.cols()) +
                            ", over 2^32 - 1 rows or columns");
  }
  const std::string problem = contents_problem(file);
  if (!problem.empty()) throw InvalidArgument("write_weight_file " + path + ": " + problem);

  const std::string bytes = serialize(file);
  std::string tmp;
  std::error_code ignored;
  if (const int err = write_and_sync(path, bytes, &tmp)) {
    if (!tmp.empty()) std::filesystem::remove(tmp, ignored);
    throw FileError(path, 0, "cannot write " + (tmp.empty() ? path + ".XXXXXX" : tmp) + ": " + error_text(err));
  }
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);  // replaces path atomically
  if (ec) {
    std::filesystem::remove(tmp, ignored);
    throw FileError(path, 0, "cannot rename " + tmp + " to it: " + ec.message());
  }
}

WeightFile read_weight_file(const std::string& path) { return parse_weight_file(read_all(path), path); }

WeightFile parse_weight_file(const std::string& data, const std::string& path) {
  if (data.empty()) throw FileError(path, 0, "the file is empty, not a GraMMaR weight file");
  if (data.size() < sizeof kMagic && std::memcmp(data.data(), kMagic, data.size()) == 0)
    throw FileError(path, 0, "truncated: " + bytes(data.size()) + " is too short for a GraMMaR weight file");
  if (data.size() < sizeof kMagic || std::memcmp(data.data(), kMagic, sizeof kMagic) != 0) {
    throw FileError(path, 0,
                    "not a GraMMaR weight file (starts with " + shown(std::string_view(data).substr(0, sizeof kMagic)) +
                        ", expected 'GRMMWGHT')");
  }
  if (data.size() < kHeaderBytes) throw FileError(path, 0, "truncated: the file ends inside the version number");
  const std::uint32_t version = get_u32(data.data() + sizeof kMagic);
  if (version > kWeightFileVersion) {
    throw FileError(path, 0,
                    "weight file version " + std::to_string(version) + " is newer than this build reads (version " +
                        std::to_string(kWeightFileVersion) + "); update GraMMaR to read it");
  }
  if (version == 0) throw FileError(path, 0, "weight file version 0 does not exist (the file is corrupt)");
  if (data.size() < kHeaderBytes + kTrailerBytes)
    throw FileError(path, 0, "truncated: " + bytes(data.size()) + " is too short for a weight file");

  // Structure first (every size checked against the bytes before the trailer), so that a trailer
  // found in the wrong place can be told apart from trailing garbage; then the checksum; then the
  // rules on the contents, which only a file that passed the checksum is held to.
  Parser in(path, data, data.size() - kTrailerBytes);
  WeightFile f;
  f.kind = in.string("the kind");
  const std::uint32_t num_meta = in.count("metadata entries", kMinMetadataBytes);
  f.metadata.reserve(num_meta);
  for (std::uint32_t i = 0; i < num_meta; ++i) {
    std::string key = in.string("metadata key " + std::to_string(i));
    std::string value = in.string("the value of metadata key " + shown(key));
    f.metadata.emplace_back(std::move(key), std::move(value));
  }
  const std::uint32_t num_tensors = in.count("tensors", kMinTensorBytes);
  f.tensors.reserve(num_tensors);
  for (std::uint32_t i = 0; i < num_tensors; ++i) {
    std::string name = in.string("the name of tensor " + std::to_string(i));
    Eigen::MatrixXf m = in.matrix(name);
    f.tensors.emplace_back(std::move(name), std::move(m));
  }

  const std::size_t end = in.at();
  const std::uint32_t stored = get_u32(data.data() + data.size() - kTrailerBytes);
  const std::uint32_t computed = crc32(data.data(), data.size() - kTrailerBytes);
  if (end != data.size() - kTrailerBytes) {
    const std::size_t extra = data.size() - kTrailerBytes - end;
    if (crc32(data.data(), end) == get_u32(data.data() + end)) {
      throw FileError(path, 0,
                      bytes(extra) + " of trailing garbage after the checksum (at byte " +
                          std::to_string(end + kTrailerBytes) + ")");
    }
    in.fail(bytes(extra) + " left over after the last tensor");
  }
  if (stored != computed) {
    char msg[128];
    std::snprintf(msg, sizeof msg, "checksum mismatch (stored 0x%08x, computed 0x%08x): the file is corrupt",
                  static_cast<unsigned>(stored), static_cast<unsigned>(computed));
    throw FileError(path, 0, msg);
  }
  const std::string problem = contents_problem(f);
  if (!problem.empty()) throw FileError(path, 0, problem);
  return f;
}

}  // namespace grammar
