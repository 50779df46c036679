#include "problems/text_files.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <mutex>
#include <random>
#include <sstream>
#include <system_error>

#include "problems/error.hpp"

namespace trajcal {
namespace {

std::string errno_text(int err) {
  return std::error_code(err, std::generic_category()).message();
}

// A suffix no other writer (thread, process, host) uses at the same time.
std::string unique_suffix() {
  static std::mutex mutex;
  static std::mt19937_64 rng{
      std::random_device{}() ^
      static_cast<std::uint64_t>(std::chrono::steady_clock::now().time_since_epoch().count())};
  static std::uint64_t counter = 0;
  std::lock_guard<std::mutex> lock(mutex);
  char buffer[64];
  std::snprintf(buffer, sizeof buffer, "%ld-%llu-%08llx", static_cast<long>(::getpid()),
                static_cast<unsigned long long>(++counter),
                static_cast<unsigned long long>(rng() & 0xffffffffu));
  return buffer;
}

void write_all(int fd, const std::string& data, const std::string& what) {
  size_t done = 0;
  while (done < data.size()) {
    const ssize_t n = ::write(fd, data.data() + done, data.size() - done);
    if (n < 0) {
      if (errno == EINTR) continue;
      throw Error("cannot write " + what + ": " + errno_text(errno));
    }
    done += static_cast<size_t>(n);
  }
}

}  // namespace

std::string trim_blanks(const std::string& s) {
  const auto b = s.find_first_not_of(" \t\r"), e = s.find_last_not_of(" \t\r");
  return b == std::string::npos ? std::string() : s.substr(b, e - b + 1);
}

std::vector<std::string> split_csv_line(const std::string& line) {
  std::vector<std::string> cells;
  std::stringstream in(line);
  std::string cell;
  while (std::getline(in, cell, ',')) cells.push_back(trim_blanks(cell));
  if (!line.empty() && line.back() == ',') cells.push_back("");
  return cells;
}

void write_file_atomically(const std::string& path, const std::string& content) {
  namespace fs = std::filesystem;
  const fs::path target(path);
  const fs::path temp =
      target.parent_path() / ("." + target.filename().string() + ".tmp-" + unique_suffix());
  const int fd = ::open(temp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
  if (fd < 0) throw Error("cannot write " + path + ": " + errno_text(errno));
  try {
    write_all(fd, content, path);
    if (::fsync(fd) != 0) throw Error("cannot write " + path + ": " + errno_text(errno));
  } catch (...) {
    ::close(fd);
    ::unlink(temp.c_str());
    throw;
  }
  if (::close(fd) != 0) {
    const int err = errno;
    ::unlink(temp.c_str());
    throw Error("cannot write " + path + ": " + errno_text(err));
  }
  if (::rename(temp.c_str(), target.c_str()) != 0) {
    const int err = errno;
    ::unlink(temp.c_str());
    throw Error("cannot rename " + temp.string() + " to " + path + ": " + errno_text(err));
  }
}

}  // namespace trajcal
