#pragma once
// A fresh directory under std::filesystem::temp_directory_path(), removed on destruction, for
// tests that write bad input files.
#include <filesystem>
#include <fstream>
#include <random>
#include <stdexcept>
#include <string>

#include "problems/error.hpp"

namespace trajcal::test {

class TempDir {
 public:
  explicit TempDir(const std::string& prefix = "trajcal-test") {
    std::random_device rd;
    for (int attempt = 0; attempt < 100; ++attempt) {
      const auto candidate = std::filesystem::temp_directory_path() /
                             (prefix + "-" + std::to_string(rd()) + std::to_string(attempt));
      std::error_code ec;
      if (std::filesystem::create_directory(candidate, ec)) {
        path_ = candidate;
        return;
      }
    }
    throw std::runtime_error("TempDir: cannot create a temporary directory");
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;

  const std::filesystem::path& path() const { return path_; }
  // Writes `text` to <dir>/<name> and returns the full path.
  std::string write(const std::string& name, const std::string& text) const {
    const auto file = path_ / name;
    std::filesystem::create_directories(file.parent_path());
    std::ofstream out(file, std::ios::binary);
    out << text;
    if (!out) throw std::runtime_error("TempDir: cannot write " + file.string());
    return file.string();
  }

 private:
  std::filesystem::path path_;
};

// The message of the trajcal::Error thrown by f, or a marker string saying what happened
// instead (so a failed expectation prints something useful).
template <class F>
std::string error_message_of(F&& f) {
  try {
    f();
  } catch (const trajcal::Error& e) {
    return e.what();
  } catch (const std::exception& e) {
    return std::string("<not a trajcal::Error: ") + e.what() + ">";
  }
  return "<no exception>";
}

// True when `message` contains "<file>:<digits>" (a file:line location).
inline bool has_file_line(const std::string& message, const std::string& file) {
  const std::string prefix = file + ":";
  for (size_t at = message.find(prefix); at != std::string::npos;
       at = message.find(prefix, at + 1)) {
    const size_t digit = at + prefix.size();
    if (digit < message.size() && message[digit] >= '0' && message[digit] <= '9') return true;
  }
  return false;
}

}  // namespace trajcal::test
