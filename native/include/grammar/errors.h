// The three kinds of failure and how they surface.
//  - A caller's bad argument: throw InvalidArgument saying what was expected and what came
//    ("expected T x 22 x 3, got 90 x 24 x 3"); Python sees ValueError.
//  - A bad file: throw FileError naming the file, the line (0 if unknown) and what was wrong;
//    Python sees grammar.FileFormatError (a ValueError).
//  - A programmer's bug: GRAMMAR_ASSERT, which aborts with the condition and location.
#pragma once

#include <cstdio>
#include <cstdlib>
#include <stdexcept>
#include <string>

namespace grammar {

class InvalidArgument : public std::invalid_argument {
 public:
  using std::invalid_argument::invalid_argument;
};

class FileError : public std::runtime_error {
 public:
  FileError(const std::string& file, int line, const std::string& what)
      : std::runtime_error(file + (line > 0 ? ":" + std::to_string(line) : std::string()) + ": " + what),
        file_(file),
        line_(line) {}
  const std::string& file() const { return file_; }
  int line() const { return line_; }

 private:
  std::string file_;
  int line_;
};

// Throws InvalidArgument naming the options struct, the field, the range and the value unless
// lo <= value <= hi (NaN is outside every range): "fit options: window must be in [2, 100000], got 1".
inline void check_range(const char* options, const char* field, double value, double lo, double hi) {
  if (value >= lo && value <= hi) return;
  char text[256];
  std::snprintf(text, sizeof text, "%s: %s must be in [%g, %g], got %g", options, field, lo, hi, value);
  throw InvalidArgument(text);
}

}  // namespace grammar

#define GRAMMAR_ASSERT(cond)                                                              \
  do {                                                                                    \
    if (!(cond)) {                                                                        \
      std::fprintf(stderr, "%s:%d: internal error: %s\n", __FILE__, __LINE__, #cond);    \
      std::abort();                                                                       \
    }                                                                                     \
  } while (0)
