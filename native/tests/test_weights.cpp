// Tests of the weight file: round trips, the exact byte layout, the CRC-32, and every way a file can
// be wrong (wrong magic, newer version, each truncation, each single-byte corruption, trailing
// bytes, sizes that do not fit) as well as what the writer refuses.
#include "grammar/weights.h"

#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <initializer_list>
#include <iterator>
#include <limits>
#include <string>

#include <unistd.h>

#include <gtest/gtest.h>

#include "grammar/errors.h"

namespace grammar {
namespace {

namespace fs = std::filesystem;

// A weight file built byte by byte, for files the writer would never produce.
class Bytes {
 public:
  Bytes& raw(const std::string& s) {
    data_ += s;
    return *this;
  }
  Bytes& u32(std::uint32_t v) {
    for (int i = 0; i < 4; ++i) data_ += static_cast<char>((v >> (8 * i)) & 0xFFu);
    return *this;
  }
  Bytes& str(const std::string& s) { return u32(static_cast<std::uint32_t>(s.size())).raw(s); }
  Bytes& f32(float f) {
    std::uint32_t bits;
    std::memcpy(&bits, &f, 4);
    return u32(bits);
  }
  Bytes& header(std::uint32_t version = kWeightFileVersion) { return raw("GRMMWGHT").u32(version); }
  // The bytes so far followed by their CRC-32.
  std::string with_crc() const {
    Bytes b = *this;
    return b.u32(crc32(data_.data(), data_.size())).data_;
  }
  const std::string& bytes() const { return data_; }

 private:
  std::string data_;
};

WeightFile small_file() {
  WeightFile f;
  f.kind = "test-net";
  f.metadata = {{"zeta", "last letter first"}, {"alpha", ""}};
  Eigen::MatrixXf w(2, 3);
  w << 1.5f, -2.0f, 0.25f, 4.0f, -0.0f, 1e-3f;
  f.tensors = {{"w", w}, {"empty", Eigen::MatrixXf(0, 0)}, {"one", Eigen::MatrixXf::Constant(1, 1, 7.0f)}};
  return f;
}

// True when both hold the same names and bit-identical values in the same order.
::testing::AssertionResult same_contents(const WeightFile& a, const WeightFile& b) {
  if (a.kind != b.kind) return ::testing::AssertionFailure() << "kind " << a.kind << " vs " << b.kind;
  if (a.metadata != b.metadata) return ::testing::AssertionFailure() << "metadata differs";
  if (a.tensors.size() != b.tensors.size()) return ::testing::AssertionFailure() << "tensor counts differ";
  for (size_t i = 0; i < a.tensors.size(); ++i) {
    const auto& [na, ma] = a.tensors[i];
    const auto& [nb, mb] = b.tensors[i];
    if (na != nb) return ::testing::AssertionFailure() << "tensor " << i << ": " << na << " vs " << nb;
    if (ma.rows() != mb.rows() || ma.cols() != mb.cols())
      return ::testing::AssertionFailure() << "tensor " << na << ": " << ma.rows() << "x" << ma.cols() << " vs "
                                           << mb.rows() << "x" << mb.cols();
    if (ma.size() && std::memcmp(ma.data(), mb.data(), sizeof(float) * ma.size()) != 0)
      return ::testing::AssertionFailure() << "tensor " << na << ": values differ";
  }
  return ::testing::AssertionSuccess();
}

// Files beside `file` whose names start with its own and a dot: the writer's temporaries
// (file.XXXXXX), and stale ones a test left there.
int temporaries(const std::string& file) {
  const fs::path f(file);
  if (!fs::is_directory(f.parent_path())) return 0;
  const std::string prefix = f.filename().string() + ".";
  int n = 0;
  for (const auto& entry : fs::directory_iterator(f.parent_path()))
    n += entry.path().filename().string().rfind(prefix, 0) == 0;
  return n;
}

class WeightFileTest : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = fs::temp_directory_path() /
           ("grammar_test_weights_" + std::to_string(::getpid()) + "_" + info->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override {
    std::error_code ignored;
    fs::remove_all(dir_, ignored);
  }

  std::string path(const std::string& name) const { return (dir_ / name).string(); }

  static void write_bytes(const std::string& p, const std::string& bytes) {
    std::ofstream out(p, std::ios::binary | std::ios::trunc);
    out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    ASSERT_TRUE(out.good()) << p;
  }
  static std::string read_bytes(const std::string& p) {
    std::ifstream in(p, std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
  }

  // Reads `bytes` as a file, expecting a FileError on that file whose message contains every part.
  void expect_read_error(const std::string& bytes, std::initializer_list<const char*> parts) {
    const std::string p = path("bad.grmw");
    write_bytes(p, bytes);
    try {
      read_weight_file(p);
      ADD_FAILURE() << "no FileError";
    } catch (const FileError& e) {
      EXPECT_EQ(e.file(), p);
      EXPECT_EQ(e.line(), 0);
      for (const char* part : parts) EXPECT_NE(std::string(e.what()).find(part), std::string::npos) << e.what();
    }
  }

  // Writes `f`, expecting an InvalidArgument whose message contains every part, and no file.
  void expect_write_error(const WeightFile& f, std::initializer_list<const char*> parts) {
    const std::string p = path("refused.grmw");
    try {
      write_weight_file(p, f);
      ADD_FAILURE() << "no InvalidArgument";
    } catch (const InvalidArgument& e) {
      for (const char* part : parts) EXPECT_NE(std::string(e.what()).find(part), std::string::npos) << e.what();
    }
    EXPECT_FALSE(fs::exists(p));
    EXPECT_EQ(temporaries(p), 0);
  }

  fs::path dir_;
};

TEST(Crc32, MatchesZlib) {
  EXPECT_EQ(crc32("123456789", 9), 0xCBF43926u);
  EXPECT_EQ(crc32("", 0), 0u);
  EXPECT_EQ(crc32("a", 1), 0xE8B7BE43u);  // zlib.crc32(b"a")
  EXPECT_EQ(crc32("The quick brown fox jumps over the lazy dog", 43), 0x414FA339u);
  // Continuing a CRC gives the CRC of the concatenation, as zlib.crc32(data, value) does.
  EXPECT_EQ(crc32("56789", 5, crc32("1234", 4)), 0xCBF43926u);
}

TEST_F(WeightFileTest, RoundTripKeepsEverythingExactlyAndInOrder) {
  WeightFile f;
  f.kind = "grammar-cvae";
  f.metadata = {{"version", "3"}, {"activation", "gelu"}, {"empty", ""}, {"ünïcode", "✓ 日本語"}};
  Eigen::MatrixXf special(2, 4);
  special << std::numeric_limits<float>::max(), std::numeric_limits<float>::lowest(),
      std::numeric_limits<float>::min(), std::numeric_limits<float>::denorm_min(), -0.0f, 0.0f, 1.0f / 3.0f,
      -123456.789f;
  f.tensors = {{"enc.w0", Eigen::MatrixXf::Random(17, 5)},
               {"enc.b0", Eigen::MatrixXf::Random(17, 1)},
               {"special", special},
               {"nothing", Eigen::MatrixXf(0, 0)},
               {"no rows", Eigen::MatrixXf(0, 4)},
               {"scalar", Eigen::MatrixXf::Constant(1, 1, -2.5f)},
               {"dec.w", Eigen::MatrixXf::Random(3, 64)}};
  const std::string p = path("w.grmw");
  write_weight_file(p, f);
  const WeightFile g = read_weight_file(p);
  EXPECT_TRUE(same_contents(f, g));
  EXPECT_TRUE(std::signbit(g.tensor("special")(1, 0)));  // -0.0 kept
  EXPECT_EQ(g.tensor("no rows").cols(), 4);

  // Writing what was read gives the same bytes.
  const std::string q = path("again.grmw");
  write_weight_file(q, g);
  EXPECT_EQ(read_bytes(p), read_bytes(q));
}

TEST_F(WeightFileTest, LayoutIsAsDocumented) {
  WeightFile f;
  f.kind = "k";
  f.metadata = {{"a", "bc"}};
  Eigen::MatrixXf t(2, 2);
  t << 1, 2, 3, 4;
  f.tensors = {{"t", t}};
  const std::string p = path("layout.grmw");
  write_weight_file(p, f);
  Bytes expected;
  expected.header().str("k").u32(1).str("a").str("bc").u32(1).str("t").u32(2).u32(2);
  expected.f32(1).f32(3).f32(2).f32(4);  // column-major
  EXPECT_EQ(read_bytes(p), expected.with_crc());
}

TEST_F(WeightFileTest, WrongMagic) {
  expect_read_error(Bytes().raw("GRMMDATA").u32(1).str("k").u32(0).u32(0).with_crc(),
                    {"not a GraMMaR weight file", "GRMMDATA"});
  expect_read_error("hello world, this is a text file\n", {"not a GraMMaR weight file"});
  expect_read_error("", {"empty"});
}

TEST_F(WeightFileTest, NewerVersionSaysBothVersions) {
  expect_read_error(Bytes().header(2).str("k").u32(0).u32(0).with_crc(),
                    {"version 2", "version 1", "newer"});
  expect_read_error(Bytes().header(0x01000000).raw("whatever a future layout holds").bytes(), {"version 16777216"});
  expect_read_error(Bytes().header(0).str("k").u32(0).u32(0).with_crc(), {"version 0"});
}

TEST_F(WeightFileTest, EveryTruncationIsAFileError) {
  const std::string p = path("full.grmw");
  write_weight_file(p, small_file());
  const std::string bytes = read_bytes(p);
  ASSERT_GT(bytes.size(), 40u);  // magic 8, version 4, kind, counts, one tensor, CRC: over 40 bytes
  for (size_t n = 0; n < bytes.size(); ++n) {
    SCOPED_TRACE("truncated to " + std::to_string(n) + " of " + std::to_string(bytes.size()) + " bytes");
    expect_read_error(bytes.substr(0, n), {});
  }
}

TEST_F(WeightFileTest, EverySingleByteCorruptionIsDetected) {
  const std::string p = path("full.grmw");
  write_weight_file(p, small_file());
  const std::string bytes = read_bytes(p);
  const std::string bad = path("corrupt.grmw");
  int failures = 0;
  for (size_t i = 0; i < bytes.size(); ++i) {
    // Each single-bit flip, all bits inverted, and the byte replaced by 0x00 and by 0x7f.
    for (int x : {0x01, 0x02, 0x04, 0x08, 0x10, 0x20, 0x40, 0x80, 0xFF, 0x100, 0x17f}) {
      std::string c = bytes;
      c[i] = static_cast<char>(x & 0x100 ? x & 0xFF : c[i] ^ x);
      if (c == bytes) continue;
      write_bytes(bad, c);
      try {
        read_weight_file(bad);
        if (failures++ < 10) ADD_FAILURE() << "byte " << i << " changed by " << x << " went unnoticed";
      } catch (const FileError&) {
      }
    }
  }
  EXPECT_EQ(failures, 0);
}

TEST_F(WeightFileTest, ChecksumMismatchIsNamed) {
  const std::string p = path("full.grmw");
  write_weight_file(p, small_file());
  std::string bytes = read_bytes(p);
  bytes[bytes.size() - 6] ^= 0x10;  // inside the last tensor's value
  expect_read_error(bytes, {"checksum mismatch"});
}

TEST_F(WeightFileTest, TrailingBytes) {
  const std::string p = path("full.grmw");
  write_weight_file(p, small_file());
  const std::string bytes = read_bytes(p);
  expect_read_error(bytes + "x", {});
  expect_read_error(bytes + std::string(4, '\0'), {});
  expect_read_error(bytes + "trailing garbage", {"trailing garbage"});
}

TEST_F(WeightFileTest, MissingFile) {
  const std::string p = path("does-not-exist.grmw");
  try {
    read_weight_file(p);
    ADD_FAILURE() << "no FileError";
  } catch (const FileError& e) {
    EXPECT_EQ(e.file(), p);
    EXPECT_NE(std::string(e.what()).find("cannot open"), std::string::npos) << e.what();
  }
  EXPECT_THROW(read_weight_file(dir_.string()), FileError);  // a directory
}

TEST_F(WeightFileTest, HugeDeclaredSizesFailBeforeAllocating) {
  // Each file is small and has a valid checksum, so only the size checks can catch it; an unchecked
  // reader would try to allocate up to 2^66 bytes (bad_alloc) or read far past the end (crash).
  const auto start = std::chrono::steady_clock::now();
  for (auto [rows, cols] : {std::pair<std::uint32_t, std::uint32_t>{0xFFFFFFFFu, 0xFFFFFFFFu},
                            {1u << 20, 1u << 12},
                            {65536u, 65536u},
                            {1u, 3u}}) {
    SCOPED_TRACE(std::to_string(rows) + " x " + std::to_string(cols));
    expect_read_error(Bytes().header().str("k").u32(0).u32(1).str("t").u32(rows).u32(cols).f32(1).f32(2).with_crc(),
                      {"tensor 't' declares", "bytes are left"});
  }
  expect_read_error(Bytes().header().u32(0xFFFFFFF0u).raw("k").u32(0).u32(0).with_crc(),
                    {"the kind declares 4294967280 bytes", "limit"});
  expect_read_error(Bytes().header().u32(kMaxWeightStringBytes).raw("k").u32(0).u32(0).with_crc(),
                    {"the kind declares", "only"});
  expect_read_error(Bytes().header().str("k").u32(0xFFFFFFFFu).u32(0).with_crc(), {"4294967295 metadata entries"});
  expect_read_error(Bytes().header().str("k").u32(0).u32(0xFFFFFFFFu).with_crc(), {"4294967295 tensors"});
  // Refusing sizes before allocating is instant (milliseconds); allocating what they claim would
  // take seconds or fail: 2 s tells the two apart even under sanitizers.
  EXPECT_LT(std::chrono::steady_clock::now() - start, std::chrono::seconds(2));
}

TEST_F(WeightFileTest, ReaderHoldsFilesToTheWritersRules) {
  // Well-formed, checksummed files that a foreign writer could produce but write_weight_file refuses.
  auto with_tensors = [](std::initializer_list<std::pair<const char*, float>> tensors) {
    Bytes b;
    b.header().str("k").u32(0).u32(static_cast<std::uint32_t>(tensors.size()));
    for (const auto& [name, value] : tensors) b.str(name).u32(1).u32(1).f32(value);
    return b.with_crc();
  };
  expect_read_error(with_tensors({{"a", 1.0f}, {"a", 2.0f}}), {"'a'", "more than once"});
  expect_read_error(with_tensors({{"", 1.0f}}), {"empty"});
  expect_read_error(with_tensors({{"a", std::nanf("")}}), {"'a'", "NaN"});
  expect_read_error(with_tensors({{"a", -INFINITY}}), {"'a'", "infinite"});
  expect_read_error(Bytes().header().str("").u32(0).u32(0).with_crc(), {"kind is empty"});
  expect_read_error(Bytes().header().str("k").u32(2).str("x").str("1").str("x").str("2").u32(0).with_crc(),
                    {"metadata key 'x' appears more than once"});
  expect_read_error(Bytes().header().str("k").u32(1).str("x").str("\xff\xfe").u32(0).with_crc(), {"not UTF-8"});
}

TEST_F(WeightFileTest, WriteRefusesNonFiniteValues) {
  for (float bad : {std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity(),
                    -std::numeric_limits<float>::infinity()}) {
    WeightFile f = small_file();
    f.tensors[0].second(1, 2) = bad;
    expect_write_error(f, {"tensor 'w'", "row 1, column 2", std::isnan(bad) ? "NaN" : "infinite"});
  }
}

TEST_F(WeightFileTest, WriteRefusesBadNames) {
  WeightFile f = small_file();
  f.kind = "";
  expect_write_error(f, {"kind is empty"});

  f = small_file();
  f.tensors.emplace_back("w", Eigen::MatrixXf::Zero(2, 2));
  expect_write_error(f, {"tensor name 'w' appears more than once"});

  f = small_file();
  f.tensors.emplace_back("", Eigen::MatrixXf::Zero(2, 2));
  expect_write_error(f, {"tensor 3", "empty"});

  f = small_file();
  f.metadata.emplace_back("zeta", "again");
  expect_write_error(f, {"metadata key 'zeta' appears more than once"});

  f = small_file();
  f.metadata.emplace_back("", "x");
  expect_write_error(f, {"metadata key 2 is empty"});

  f = small_file();
  f.metadata.emplace_back("bytes", "\xc3\x28");
  expect_write_error(f, {"'bytes'", "not UTF-8"});
}

TEST_F(WeightFileTest, LookupsNameWhatIsMissing) {
  const WeightFile f = small_file();
  EXPECT_TRUE(f.has_tensor("w"));
  EXPECT_FALSE(f.has_tensor("enc.w9"));
  EXPECT_EQ(f.tensor("one")(0, 0), 7.0f);
  EXPECT_TRUE(f.has_meta("alpha"));
  EXPECT_FALSE(f.has_meta("beta"));
  EXPECT_EQ(f.meta("zeta"), "last letter first");
  try {
    f.tensor("enc.w9");
    ADD_FAILURE() << "no InvalidArgument";
  } catch (const InvalidArgument& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("'enc.w9'"), std::string::npos) << what;
    EXPECT_NE(what.find("test-net"), std::string::npos) << what;
    EXPECT_NE(what.find("'empty'"), std::string::npos) << what;  // lists what it has
  }
  try {
    f.meta("beta");
    ADD_FAILURE() << "no InvalidArgument";
  } catch (const InvalidArgument& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("'beta'"), std::string::npos) << what;
    EXPECT_NE(what.find("test-net"), std::string::npos) << what;
  }
}

TEST_F(WeightFileTest, AtomicWriteReplacesAndLeavesNoTemporary) {
  const std::string p = path("w.grmw");
  write_weight_file(p, small_file());
  EXPECT_EQ(temporaries(p), 0);

  // A stale temporary from a crashed writer is left alone (the temporary names are unique);
  // the file is replaced as a whole.
  write_bytes(p + ".tmp", "half a file from a crash");
  WeightFile g = small_file();
  g.kind = "second";
  g.tensors.resize(1);
  write_weight_file(p, g);
  EXPECT_EQ(temporaries(p), 1);  // the stale one alone
  EXPECT_TRUE(same_contents(read_weight_file(p), g));

  // A write that cannot happen leaves nothing behind and names the file.
  const std::string nowhere = path("no-such-dir/w.grmw");
  try {
    write_weight_file(nowhere, g);
    ADD_FAILURE() << "no FileError";
  } catch (const FileError& e) {
    EXPECT_EQ(e.file(), nowhere);
    EXPECT_NE(std::string(e.what()).find("cannot write"), std::string::npos) << e.what();
  }
  EXPECT_EQ(temporaries(nowhere), 0);

  // The path is a directory: the rename fails and the temporary is removed.
  const std::string sub = path("sub");
  fs::create_directories(sub);
  EXPECT_THROW(write_weight_file(sub, g), FileError);
  EXPECT_EQ(temporaries(sub), 0);
}

}  // namespace
}  // namespace grammar
