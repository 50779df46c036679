#include "hardware/candump_log.hpp"

#include <time.h>

#include <cerrno>
#include <cmath>
#include <cstring>

#include "problems/error.hpp"

namespace trajcal::can {
namespace {

constexpr std::int64_t kMicrosecondsPerSecond = 1000000;

bool is_space(char c) {
  return c == ' ' || c == '\t';
}

void check_interface_name(const std::string& interface) {
  if (interface.empty()) throw Error("candump log: empty interface name");
  for (char c : interface)
    if (is_space(c) || c == '\n' || c == '\r')
      throw Error("candump log: interface name '" + interface + "' contains white space");
}

// "(sec.usec) iface " into out; returns the length.
int format_prefix(std::int64_t time_us, const std::string& interface, char* out, size_t size) {
  if (time_us < 0)
    throw Error("candump log: negative timestamp " + std::to_string(time_us) + " µs");
  return std::snprintf(out, size, "(%010lld.%06lld) %s ",
                       static_cast<long long>(time_us / kMicrosecondsPerSecond),
                       static_cast<long long>(time_us % kMicrosecondsPerSecond), interface.c_str());
}

std::int64_t timestamp_us_of(double timestamp_s) {
  if (!(timestamp_s >= 0.0) || !std::isfinite(timestamp_s))
    throw Error("candump log: frame timestamp " + std::to_string(timestamp_s) +
                " s is negative or not finite");
  return static_cast<std::int64_t>(std::llround(timestamp_s * 1e6));
}

void default_wait_until(double start_s, double offset_s) {
  const double deadline = start_s + offset_s;
  timespec at{};
  at.tv_sec = static_cast<time_t>(deadline);
  at.tv_nsec = static_cast<long>((deadline - std::floor(deadline)) * 1e9);
  while (::clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &at, nullptr) == EINTR) {
  }
}

}  // namespace

std::string format_candump_line(std::int64_t time_us, const std::string& interface,
                                const Frame& frame) {
  check_interface_name(interface);
  char stamp[48];
  format_prefix(time_us, "", stamp, sizeof stamp);  // "(sec.usec)  "
  return std::string(stamp, std::strlen(stamp) - 1) + interface + " " + to_candump_text(frame);
}

CandumpRecord parse_candump_line(const std::string& line) {
  CandumpRecord record;
  size_t at = 0;
  const auto fail = [&line](size_t position, const std::string& what) -> void {
    throw Error("column " + std::to_string(position + 1) + ": " + what + " in '" + line + "'");
  };
  if (line.empty() || line[0] != '(') fail(0, "expected '(' and a timestamp");
  ++at;
  std::int64_t seconds = 0;
  const size_t seconds_begin = at;
  while (at < line.size() && line[at] >= '0' && line[at] <= '9') {
    if (seconds > (INT64_MAX / 10 - 9) / kMicrosecondsPerSecond) fail(at, "timestamp too large");
    seconds = seconds * 10 + (line[at++] - '0');
  }
  if (at == seconds_begin || at >= line.size() || line[at] != '.')
    fail(at, "expected the timestamp as (seconds.microseconds)");
  ++at;
  const size_t fraction_begin = at;
  std::int64_t fraction = 0;
  while (at < line.size() && line[at] >= '0' && line[at] <= '9') {
    if (at - fraction_begin == 6) fail(at, "more than 6 fractional digits in the timestamp");
    fraction = fraction * 10 + (line[at++] - '0');
  }
  const size_t fraction_digits = at - fraction_begin;
  if (fraction_digits == 0) fail(at, "no digits after '.' in the timestamp");
  for (size_t i = fraction_digits; i < 6; ++i) fraction *= 10;
  if (at >= line.size() || line[at] != ')') fail(at, "expected ')' after the timestamp");
  ++at;
  record.time_us = seconds * kMicrosecondsPerSecond + fraction;

  const auto skip_spaces = [&] {
    while (at < line.size() && is_space(line[at])) ++at;
  };
  const auto token = [&] {
    const size_t begin = at;
    while (at < line.size() && !is_space(line[at])) ++at;
    return line.substr(begin, at - begin);
  };
  skip_spaces();
  record.interface = token();
  if (record.interface.empty()) fail(at, "expected an interface name after the timestamp");
  skip_spaces();
  const size_t frame_column = at;
  const std::string frame_text = token();
  if (frame_text.empty()) fail(at, "expected a frame (ID#DATA) after the interface");
  try {
    record.frame = parse_candump_text(frame_text);
  } catch (const Error& e) {
    fail(frame_column, e.what());
  }
  skip_spaces();
  const std::string direction = token();  // newer can-utils may append R (received) / T (sent)
  if (!direction.empty() && direction != "R" && direction != "T")
    fail(at - direction.size(), "unexpected text '" + direction + "' after the frame");
  skip_spaces();
  if (at != line.size()) fail(at, "unexpected text after the frame");
  record.frame.timestamp = static_cast<double>(record.time_us) * 1e-6;
  return record;
}

CandumpWriter::CandumpWriter(const std::string& path, std::string interface)
    : path_(path), interface_(std::move(interface)) {
  check_interface_name(interface_);
  if (interface_.size() > 64)
    throw Error("candump log: interface name '" + interface_ + "' is longer than 64 characters");
  file_ = std::fopen(path_.c_str(), "w");
  if (!file_) throw Error(path_ + ": cannot create the CAN log: " + std::strerror(errno));
  std::setvbuf(file_, nullptr, _IOFBF, 1 << 16);
}

CandumpWriter::~CandumpWriter() {
  if (file_) std::fclose(file_);
}

void CandumpWriter::write(const Frame& frame) {
  write(frame, timestamp_us_of(frame.timestamp));
}

void CandumpWriter::write(const Frame& frame, std::int64_t time_us) {
  char line[96 + kCandumpTextCapacity];
  int length = format_prefix(time_us, interface_, line, 96);
  char text[kCandumpTextCapacity];
  const int text_length = format_candump_text(frame, text);
  std::memcpy(line + length, text, static_cast<size_t>(text_length));
  length += text_length;
  line[length++] = '\n';
  if (std::fwrite(line, 1, static_cast<size_t>(length), file_) != static_cast<size_t>(length))
    throw Error(path_ + ": cannot write the CAN log: " + std::strerror(errno));
  ++lines_;
}

void CandumpWriter::flush() {
  if (std::fflush(file_) != 0)
    throw Error(path_ + ": cannot write the CAN log: " + std::strerror(errno));
}

CandumpReader::CandumpReader(const std::string& path, MalformedLines policy)
    : path_(path), policy_(policy) {
  file_ = std::fopen(path_.c_str(), "r");
  if (!file_) throw Error(path_ + ": cannot open the CAN log: " + std::strerror(errno));
}

CandumpReader::~CandumpReader() {
  if (file_) std::fclose(file_);
}

bool CandumpReader::next(CandumpRecord& record) {
  for (;;) {
    line_.clear();
    int c = 0;
    bool any = false;
    while ((c = std::fgetc(file_)) != EOF) {
      any = true;
      if (c == '\n') break;
      line_ += static_cast<char>(c);
    }
    if (!any) {
      if (std::ferror(file_)) throw Error(path_ + ": read error: " + std::strerror(errno));
      return false;
    }
    ++line_number_;
    if (!line_.empty() && line_.back() == '\r') line_.pop_back();
    size_t first = 0;
    while (first < line_.size() && is_space(line_[first])) ++first;
    if (first == line_.size() || line_[first] == '#') continue;
    try {
      record = parse_candump_line(line_.substr(first));
    } catch (const Error& e) {
      const std::string message = path_ + ":" + std::to_string(line_number_) + ": " + e.what();
      if (policy_ == MalformedLines::Throw) throw Error(message);
      ++malformed_;
      last_malformed_ = message;
      continue;
    }
    record.line = line_number_;
    return true;
  }
}

std::vector<CandumpRecord> read_candump_log(const std::string& path, MalformedLines policy,
                                            long* malformed) {
  CandumpReader reader(path, policy);
  std::vector<CandumpRecord> records;
  CandumpRecord record;
  while (reader.next(record)) records.push_back(record);
  if (malformed) *malformed = reader.malformed();
  return records;
}

ReplayResult replay_candump(CandumpReader& reader, Transport& out, const ReplayOptions& options) {
  ReplayResult result;
  const bool timed = options.speed > 0 && std::isfinite(options.speed);
  const double start_s = monotonic_time_s();
  bool first = true;
  std::int64_t first_us = 0, last_us = 0;
  CandumpRecord record;
  while (reader.next(record)) {
    if ((!options.interface.empty() && record.interface != options.interface) ||
        record.frame.error) {
      ++result.frames_skipped;
      continue;
    }
    if (first) {
      first_us = record.time_us;
      first = false;
    }
    if (record.time_us < last_us)
      throw Error(reader.path() + ":" + std::to_string(record.line) +
                  ": timestamp goes backwards (" + std::to_string(record.time_us) + " µs after " +
                  std::to_string(last_us) + " µs)");
    last_us = record.time_us;
    if (timed) {
      const double offset_s = static_cast<double>(record.time_us - first_us) * 1e-6 / options.speed;
      if (options.wait_until) {
        options.wait_until(offset_s);
      } else {
        default_wait_until(start_s, offset_s);
      }
    }
    const double give_up_s = monotonic_time_s() + options.would_block_retry_s;
    TransportStatus status;
    while ((status = out.send(record.frame)) == TransportStatus::WouldBlock &&
           monotonic_time_s() < give_up_s) {
      const timespec pause{0, 100000};
      ::nanosleep(&pause, nullptr);
    }
    if (status != TransportStatus::Ok)
      throw Error(reader.path() + ":" + std::to_string(record.line) + ": replay onto " +
                  out.name() + " failed: " + transport_status_name(status) +
                  (out.last_error().empty() ? "" : " (" + out.last_error() + ")"));
    ++result.frames_sent;
  }
  result.malformed = reader.malformed();
  result.log_duration_s = static_cast<double>(last_us - first_us) * 1e-6;
  return result;
}

ReplayResult replay_candump_file(const std::string& path, Transport& out,
                                 const ReplayOptions& options, MalformedLines policy) {
  CandumpReader reader(path, policy);
  return replay_candump(reader, out, options);
}

}  // namespace trajcal::can
