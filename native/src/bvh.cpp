// The BVH reader (parse_bvh, read_bvh) and forward kinematics of the rig it describes.
#include "grammar/bvh.h"

#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <memory>
#include <string_view>

#include <Eigen/Geometry>

#include "grammar/errors.h"

namespace grammar {
namespace {

constexpr double kDegreesToRadians = 3.14159265358979323846 / 180.0;
constexpr int kMaxChannelsPerJoint = 6;
constexpr size_t kMinJointsPerParallelRun = 4096;  // frames x joints; fewer are faster on one thread

struct Token {
  std::string_view text;  // empty at end of input
  int line = 1;
};

bool is_space(char c) {
  return c == ' ' || c == '\t' || c == '\n' || c == '\r' || c == '\v' || c == '\f';
}

bool is_brace(std::string_view s) { return s == "{" || s == "}"; }

char ascii_upper(char c) { return c >= 'a' && c <= 'z' ? static_cast<char>(c - 'a' + 'A') : c; }

bool equals_ignoring_case(std::string_view a, std::string_view b) {
  if (a.size() != b.size()) return false;
  for (size_t i = 0; i < a.size(); ++i) {
    if (ascii_upper(a[i]) != ascii_upper(b[i])) return false;
  }
  return true;
}

// A token as messages show it: quoted, non-printable bytes escaped, long ones shortened.
std::string describe(const Token& t) {
  if (t.text.empty()) return "end of file";
  constexpr size_t kMaxShown = 40;
  std::string out = "'";
  for (size_t i = 0; i < t.text.size() && i < kMaxShown; ++i) {
    const unsigned char c = static_cast<unsigned char>(t.text[i]);
    if (c >= 0x20 && c < 0x7f) {
      out += static_cast<char>(c);
    } else {
      char hex[8];
      std::snprintf(hex, sizeof hex, "\\x%02x", c);
      out += hex;
    }
  }
  if (t.text.size() > kMaxShown) out += "...";
  return out + "'";
}

// Splits text into whitespace-separated tokens, '{' and '}' always being tokens of their own,
// and counts lines (LF, CRLF or a lone CR).
class Lexer {
 public:
  Lexer(std::string_view text, const std::string& source)
      : p_(text.data()), end_(text.data() + text.size()), source_(source) {}

  Token next() {
    skip_space();
    Token t;
    t.line = line_;
    if (p_ == end_) return t;
    const char* start = p_;
    if (*p_ == '{' || *p_ == '}') {
      ++p_;
    } else {
      while (p_ != end_ && !is_space(*p_) && *p_ != '{' && *p_ != '}') ++p_;
    }
    t.text = std::string_view(start, static_cast<size_t>(p_ - start));
    return t;
  }

  Token peek() const {
    Lexer copy = *this;
    return copy.next();
  }

  // Whether the next token exists, is on this line and is not a brace.
  bool word_follows_on_line(int line) const {
    const Token t = peek();
    return !t.text.empty() && t.line == line && !is_brace(t.text);
  }

  size_t bytes_left() const { return static_cast<size_t>(end_ - p_); }

  [[noreturn]] void fail(int line, const std::string& what) const { throw FileError(source_, line, what); }

 private:
  void skip_space() {
    while (p_ != end_ && is_space(*p_)) {
      if (*p_ == '\n' || (*p_ == '\r' && (p_ + 1 == end_ || p_[1] != '\n'))) ++line_;
      ++p_;
    }
  }

  const char* p_;
  const char* end_;
  int line_ = 1;
  const std::string& source_;
};

enum class NumberStatus { kOk, kNotANumber, kOutOfRange };

// Parses a whole token as a double (an optional leading '+' allowed). NaN and infinity parse
// as such; callers reject them.
NumberStatus to_double(std::string_view s, double* out) {
  if (s.size() > 1 && s[0] == '+' && s[1] != '-') s.remove_prefix(1);
  const char* end = s.data() + s.size();
  const auto [ptr, ec] = std::from_chars(s.data(), end, *out);
  if (ptr != end || s.empty()) return NumberStatus::kNotANumber;
  if (ec == std::errc::result_out_of_range) return NumberStatus::kOutOfRange;
  return ec == std::errc() ? NumberStatus::kOk : NumberStatus::kNotANumber;
}

bool to_integer(std::string_view s, long long* out) {
  if (s.size() > 1 && s[0] == '+' && s[1] != '-') s.remove_prefix(1);
  const char* end = s.data() + s.size();
  const auto [ptr, ec] = std::from_chars(s.data(), end, *out);
  return ec == std::errc() && ptr == end && !s.empty();
}

bool parse_channel(std::string_view name, BvhChannel* out) {
  static const std::pair<const char*, BvhChannel> kNames[] = {
      {"Xposition", BvhChannel::kXposition}, {"Yposition", BvhChannel::kYposition},
      {"Zposition", BvhChannel::kZposition}, {"Xrotation", BvhChannel::kXrotation},
      {"Yrotation", BvhChannel::kYrotation}, {"Zrotation", BvhChannel::kZrotation}};
  for (const auto& [text, channel] : kNames) {
    if (equals_ignoring_case(name, text)) {
      *out = channel;
      return true;
    }
  }
  return false;
}

bool is_rotation(BvhChannel c) {
  return c == BvhChannel::kXrotation || c == BvhChannel::kYrotation || c == BvhChannel::kZrotation;
}

int axis_of(BvhChannel c) {
  switch (c) {
    case BvhChannel::kXposition:
    case BvhChannel::kXrotation:
      return 0;
    case BvhChannel::kYposition:
    case BvhChannel::kYrotation:
      return 1;
    default:
      return 2;
  }
}

// "joint 'Hips' channel Xrotation" for a column of BvhMotion::frames.
std::string describe_column(const BvhMotion& m, int column) {
  for (const BvhJoint& j : m.joints) {
    const int k = column - j.first_channel;
    if (k >= 0 && k < static_cast<int>(j.channels.size())) {
      return "joint '" + j.name + "' channel " + bvh_channel_name(j.channels[static_cast<size_t>(k)]);
    }
  }
  return "column " + std::to_string(column);
}

// Reads "JOINT name" / "ROOT name" (the keyword already read) up to its '{' and appends the joint.
void begin_joint(Lexer& lex, const Token& keyword, int parent, BvhMotion* m) {
  std::string name;
  while (lex.word_follows_on_line(keyword.line)) {
    if (!name.empty()) name += ' ';
    name += lex.next().text;
  }
  if (name.empty()) lex.fail(keyword.line, "expected a joint name after " + std::string(keyword.text));
  const Token brace = lex.next();
  if (brace.text != "{") {
    lex.fail(brace.line, "expected '{' after " + std::string(keyword.text) + " " + name + ", got " + describe(brace));
  }
  BvhJoint joint;
  joint.name = std::move(name);
  joint.parent = parent;
  m->joints.push_back(std::move(joint));
}

void read_offset(Lexer& lex, Vec3* offset) {
  for (int axis = 0; axis < 3; ++axis) {
    const Token t = lex.next();
    double v = 0.0;
    if (to_double(t.text, &v) != NumberStatus::kOk || !std::isfinite(v)) {
      lex.fail(t.line, "expected 3 finite numbers after OFFSET, got " + describe(t));
    }
    (*offset)[axis] = v;
  }
}

void read_channels(Lexer& lex, BvhJoint* joint) {
  const Token count_token = lex.next();
  long long count = 0;
  if (!to_integer(count_token.text, &count) || count < 0 || count > kMaxChannelsPerJoint) {
    lex.fail(count_token.line, "expected a channel count from 0 to 6 after CHANNELS, got " + describe(count_token));
  }
  std::vector<Token> names;
  while (lex.word_follows_on_line(count_token.line)) names.push_back(lex.next());
  if (static_cast<long long>(names.size()) != count) {
    lex.fail(count_token.line, "CHANNELS of joint '" + joint->name + "' declares " + std::to_string(count) +
                               " channels but " + std::to_string(names.size()) + " names follow on the line");
  }
  for (const Token& name : names) {
    BvhChannel channel;
    if (!parse_channel(name.text, &channel)) {
      lex.fail(name.line, "unknown channel name " + describe(name) + " in joint '" + joint->name +
                              "': expected Xposition, Yposition, Zposition, Xrotation, Yrotation or Zrotation");
    }
    for (BvhChannel seen : joint->channels) {
      if (seen == channel) lex.fail(name.line, "channel " + describe(name) + " listed twice in joint '" + joint->name + "'");
    }
    joint->channels.push_back(channel);
  }
}

// Reads from ROOT to its closing brace. Returns the number of channels.
int parse_hierarchy(Lexer& lex, BvhMotion* m) {
  const Token root = lex.next();
  if (!equals_ignoring_case(root.text, "ROOT")) {
    lex.fail(root.line, "expected ROOT (the first joint) after HIERARCHY, got " + describe(root));
  }
  begin_joint(lex, root, -1, m);

  struct Open {
    int joint;
    int line;  // of its ROOT, JOINT or End keyword
    bool has_offset = false;
    bool has_channels = false;
  };
  std::vector<Open> open = {{0, root.line}};
  int num_channels = 0;
  while (!open.empty()) {
    const Token t = lex.next();
    Open& top = open.back();
    const int current = top.joint;
    const auto what = [&] {
      const BvhJoint& joint = m->joints[static_cast<size_t>(current)];
      return (joint.end_site ? "End Site of '" : "joint '") + joint.name + "' (opened at line " +
             std::to_string(open.back().line) + ")";
    };
    if (equals_ignoring_case(t.text, "OFFSET")) {
      if (top.has_offset) lex.fail(t.line, "second OFFSET in " + what());
      top.has_offset = true;
      read_offset(lex, &m->joints[current].offset);
    } else if (equals_ignoring_case(t.text, "CHANNELS")) {
      if (m->joints[current].end_site) lex.fail(t.line, "unexpected CHANNELS in " + what() + ": End Sites have none");
      if (top.has_channels) lex.fail(t.line, "second CHANNELS in " + what());
      top.has_channels = true;
      BvhJoint& joint = m->joints[current];
      read_channels(lex, &joint);
      joint.first_channel = num_channels;
      num_channels += static_cast<int>(joint.channels.size());
    } else if (equals_ignoring_case(t.text, "JOINT") || equals_ignoring_case(t.text, "End")) {
      if (m->joints[current].end_site) lex.fail(t.line, "unexpected " + describe(t) + " in " + what() + ": End Sites have no children");
      if (equals_ignoring_case(t.text, "JOINT")) {
        begin_joint(lex, t, current, m);
      } else {
        const Token site = lex.next();
        if (!equals_ignoring_case(site.text, "Site")) lex.fail(site.line, "expected 'Site' after 'End', got " + describe(site));
        const Token brace = lex.next();
        if (brace.text != "{") lex.fail(brace.line, "expected '{' after End Site, got " + describe(brace));
        BvhJoint end;
        end.name = m->joints[current].name + "_end";
        end.parent = current;
        end.end_site = true;
        m->joints.push_back(std::move(end));
      }
      open.push_back({static_cast<int>(m->joints.size()) - 1, t.line});
    } else if (t.text == "}") {
      if (!top.has_offset) lex.fail(t.line, "no OFFSET in " + what());
      open.pop_back();
    } else if (t.text.empty() || equals_ignoring_case(t.text, "MOTION")) {
      lex.fail(t.line, "unbalanced braces: expected '}' closing " + what() + ", got " + describe(t));
    } else {
      lex.fail(t.line, "unknown keyword " + describe(t) + " in " + what() +
                           ": expected OFFSET, CHANNELS, JOINT, End Site or '}'");
    }
  }
  const Token after = lex.peek();
  if (equals_ignoring_case(after.text, "ROOT")) {
    lex.fail(after.line, "a second ROOT: files with several hierarchies are not supported");
  }
  if (after.text == "}") lex.fail(after.line, "unbalanced braces: '}' without a matching '{'");
  return num_channels;
}

// Reads a label such as "Frame Time:" (its words and colon however spaced) and returns the
// token of its value.
Token read_labelled(Lexer& lex, std::initializer_list<std::string_view> words, const std::string& label) {
  size_t index = 0;
  for (std::string_view word : words) {
    const Token t = lex.next();
    const bool last = ++index == words.size();
    std::string_view rest = t.text.substr(std::min(word.size(), t.text.size()));
    if (!equals_ignoring_case(t.text.substr(0, word.size()), word) || (!last && !rest.empty()) ||
        (!rest.empty() && rest[0] != ':')) {
      lex.fail(t.line, "expected '" + label + "', got " + describe(t));
    }
    if (!last) continue;
    int line = t.line;
    if (rest.empty() && lex.peek().text.substr(0, 1) == ":") {
      const Token colon = lex.next();
      rest = colon.text;
      line = colon.line;
    }
    if (!rest.empty()) rest.remove_prefix(1);  // the colon
    if (!rest.empty()) return Token{rest, line};
  }
  return lex.next();
}

// A frame may wrap over several lines, but no line may hold values of two frames: a line with
// extra values would otherwise shift every later frame's channels. Fails on `line`, where
// `frame` ended after `on_line` values and `extra` more follow.
[[noreturn]] void fail_frame_inside_line(const Lexer& lex, int line, size_t frame, size_t row_size, size_t on_line,
                                         size_t extra) {
  const std::string f = "frame " + std::to_string(frame) + " (counting from 0): ";
  if (on_line == row_size) {
    lex.fail(line, f + "expected " + std::to_string(row_size) + " values on its line, got " +
                       std::to_string(on_line + extra));
  }
  lex.fail(line, f + "expected " + std::to_string(row_size) + " values, but its last line holds " +
                     std::to_string(extra) + " more after them (a line must not hold values of two frames)");
}

// How many words follow on `line` (the lexer is a copy).
size_t words_left_on_line(Lexer lex, int line) {
  size_t n = 0;
  while (lex.word_follows_on_line(line)) lex.next(), ++n;
  return n;
}

void parse_motion(Lexer& lex, int num_channels, BvhMotion* m) {
  const Token motion = lex.next();
  if (!equals_ignoring_case(motion.text, "MOTION")) {
    lex.fail(motion.line, "expected MOTION after the hierarchy, got " + describe(motion));
  }
  const Token frames_token = read_labelled(lex, {"Frames"}, "Frames:");
  long long num_frames = 0;
  if (!to_integer(frames_token.text, &num_frames)) {
    lex.fail(frames_token.line, "expected the number of frames after 'Frames:', got " + describe(frames_token));
  }
  if (num_frames < 0) lex.fail(frames_token.line, "the number of frames is negative: " + describe(frames_token));
  if (num_frames > std::numeric_limits<int>::max()) {
    lex.fail(frames_token.line, "the number of frames is too large: " + describe(frames_token));
  }
  const Token time_token = read_labelled(lex, {"Frame", "Time"}, "Frame Time:");
  double frame_time = 0.0;
  if (to_double(time_token.text, &frame_time) != NumberStatus::kOk || !std::isfinite(frame_time) ||
      frame_time <= 0.0) {
    lex.fail(time_token.line, "expected a positive Frame Time in seconds, got " + describe(time_token));
  }
  m->frame_time = frame_time;
  if (num_channels == 0 && num_frames > 0) {  // no values bound them: forward kinematics would allocate them all
    lex.fail(frames_token.line, "the hierarchy has no channels, so its " + std::to_string(num_frames) +
                                    " frames hold no motion");
  }

  const size_t expected = static_cast<size_t>(num_frames) * static_cast<size_t>(num_channels);
  std::vector<double> values;
  values.reserve(std::min(expected, lex.bytes_left() / 2 + 1));  // each value takes 2+ bytes
  const size_t row_size = static_cast<size_t>(num_channels);
  int last_line = 0;      // the line of the value read last
  size_t on_line = 0;     // values of the current frame on that line
  while (values.size() < expected) {
    const Token t = lex.next();
    const bool frame_done = !values.empty() && values.size() % row_size == 0;
    if (frame_done && !t.text.empty() && t.line == last_line) {
      fail_frame_inside_line(lex, t.line, values.size() / row_size - 1, row_size, on_line,
                             1 + words_left_on_line(lex, t.line));
    }
    on_line = (t.line == last_line && !frame_done) ? on_line + 1 : 1;
    if (t.text.empty()) {
      lex.fail(t.line, "truncated motion: expected " + std::to_string(num_frames) + " frames of " +
                           std::to_string(num_channels) + " values, got end of file after " +
                           std::to_string(values.size() / row_size) + " complete frames (" +
                           std::to_string(values.size()) + " values)");
    }
    double v = 0.0;
    const NumberStatus status = to_double(t.text, &v);
    if (status != NumberStatus::kOk || !std::isfinite(v)) {
      const std::string where = "frame " + std::to_string(values.size() / row_size) + " (counting from 0), " +
                                describe_column(*m, static_cast<int>(values.size() % row_size));
      if (status == NumberStatus::kNotANumber) lex.fail(t.line, "expected a number for " + where + ", got " + describe(t));
      lex.fail(t.line, "NaN, infinite or out-of-range value " + describe(t) + " in " + where);
    }
    values.push_back(v);
    last_line = t.line;
  }
  if (expected > 0 && lex.word_follows_on_line(last_line)) {
    fail_frame_inside_line(lex, last_line, static_cast<size_t>(num_frames) - 1, row_size, on_line,
                           words_left_on_line(lex, last_line));
  }
  m->frames = Eigen::Map<const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>(
      values.data(), static_cast<Eigen::Index>(num_frames), num_channels);
}

Mat3 axis_rotation(BvhChannel c, double degrees) {
  return Eigen::AngleAxisd(degrees * kDegreesToRadians, Vec3::Unit(axis_of(c))).toRotationMatrix();
}

// The local rotation of `joint` from `row`, one frame's values.
Mat3 local_rotation(const BvhJoint& joint, const double* row) {
  Mat3 r = Mat3::Identity();
  for (size_t k = 0; k < joint.channels.size(); ++k) {
    if (is_rotation(joint.channels[k])) r *= axis_rotation(joint.channels[k], row[joint.first_channel + static_cast<int>(k)]);
  }
  return r;
}

// The OFFSET with each position channel replacing its axis.
Vec3 local_translation(const BvhJoint& joint, const double* row) {
  Vec3 t = joint.offset;
  for (size_t k = 0; k < joint.channels.size(); ++k) {
    if (!is_rotation(joint.channels[k])) t[axis_of(joint.channels[k])] = row[joint.first_channel + static_cast<int>(k)];
  }
  return t;
}

// Throws InvalidArgument unless parents precede children and channels lie within the frames.
void check_rig(const BvhMotion& m) {
  for (size_t j = 0; j < m.joints.size(); ++j) {
    const BvhJoint& joint = m.joints[j];
    if (joint.parent < -1 || joint.parent >= static_cast<int>(j)) {
      throw InvalidArgument("BVH joint " + std::to_string(j) + " '" + joint.name + "': expected a parent in [-1, " +
                            std::to_string(j) + "), got " + std::to_string(joint.parent));
    }
    const long long last = static_cast<long long>(joint.first_channel) + static_cast<long long>(joint.channels.size());
    if (joint.first_channel < 0 || last > m.num_channels()) {
      throw InvalidArgument("BVH joint '" + joint.name + "': channels " + std::to_string(joint.first_channel) + " to " +
                            std::to_string(last) + " lie outside the " + std::to_string(m.num_channels()) +
                            " columns of frames");
    }
  }
}

}  // namespace

const char* bvh_channel_name(BvhChannel channel) {
  switch (channel) {
    case BvhChannel::kXposition: return "Xposition";
    case BvhChannel::kYposition: return "Yposition";
    case BvhChannel::kZposition: return "Zposition";
    case BvhChannel::kXrotation: return "Xrotation";
    case BvhChannel::kYrotation: return "Yrotation";
    case BvhChannel::kZrotation: return "Zrotation";
  }
  return "?";
}

int BvhMotion::find(const std::string& name) const {
  for (size_t j = 0; j < joints.size(); ++j) {
    if (joints[j].name == name) return static_cast<int>(j);
  }
  return -1;
}

BvhMotion parse_bvh(const std::string& text, const std::string& source) {
  std::string_view view(text);
  if (view.substr(0, 3) == "\xEF\xBB\xBF") view.remove_prefix(3);  // UTF-8 byte order mark
  Lexer lex(view, source);
  BvhMotion m;
  m.source = source;
  const Token first = lex.next();
  if (!equals_ignoring_case(first.text, "HIERARCHY")) {
    lex.fail(first.line, "expected HIERARCHY at the start of a BVH file, got " + describe(first));
  }
  const int num_channels = parse_hierarchy(lex, &m);
  parse_motion(lex, num_channels, &m);
  return m;
}

BvhMotion read_bvh(const std::string& path) {
  std::unique_ptr<std::FILE, int (*)(std::FILE*)> file(std::fopen(path.c_str(), "rb"), &std::fclose);
  if (!file) throw FileError(path, 0, std::string("cannot open: ") + std::strerror(errno));
  std::string text;
  char buffer[1 << 16];
  size_t n = 0;
  while ((n = std::fread(buffer, 1, sizeof buffer, file.get())) > 0) text.append(buffer, n);
  if (std::ferror(file.get())) throw FileError(path, 0, std::string("cannot read: ") + std::strerror(errno));
  return parse_bvh(text, path);
}

Mat3 bvh_local_rotation(const BvhMotion& motion, int frame, int joint) {
  if (frame < 0 || frame >= motion.num_frames()) {
    throw InvalidArgument("expected a frame in [0, " + std::to_string(motion.num_frames()) + "), got " +
                          std::to_string(frame));
  }
  if (joint < 0 || joint >= static_cast<int>(motion.joints.size())) {
    throw InvalidArgument("expected a joint in [0, " + std::to_string(motion.joints.size()) + "), got " +
                          std::to_string(joint));
  }
  check_rig(motion);
  return local_rotation(motion.joints[static_cast<size_t>(joint)], motion.frames.row(frame).data());
}

BvhPoses bvh_forward_kinematics(const BvhMotion& motion) {
  check_rig(motion);
  BvhPoses poses;
  poses.num_frames = motion.num_frames();
  poses.num_joints = static_cast<int>(motion.joints.size());
  const size_t num_joints = motion.joints.size();
  poses.positions.resize(static_cast<size_t>(poses.num_frames) * num_joints);
  poses.rotations.resize(static_cast<size_t>(poses.num_frames) * num_joints);
  const bool parallel = poses.positions.size() >= kMinJointsPerParallelRun;
#pragma omp parallel for schedule(static) if (parallel)
  for (int f = 0; f < poses.num_frames; ++f) {
    const double* row = motion.frames.data() + static_cast<Eigen::Index>(f) * motion.frames.cols();
    Vec3* p = poses.positions.data() + static_cast<size_t>(f) * num_joints;
    Mat3* g = poses.rotations.data() + static_cast<size_t>(f) * num_joints;
    for (size_t j = 0; j < num_joints; ++j) {
      const BvhJoint& joint = motion.joints[j];
      const Mat3 r = local_rotation(joint, row);
      const Vec3 t = local_translation(joint, row);
      if (joint.parent < 0) {
        p[j] = t;
        g[j] = r;
      } else {
        const size_t parent = static_cast<size_t>(joint.parent);
        p[j] = p[parent] + g[parent] * t;
        g[j] = g[parent] * r;
      }
    }
  }
  return poses;
}

}  // namespace grammar
