#include "hardware/slcan.hpp"

#include <fcntl.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <termios.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>

#include "problems/error.hpp"

namespace trajcal::can {
namespace {

constexpr int kBitrates[] = {10000, 20000, 50000, 100000, 125000, 250000, 500000, 800000, 1000000};
constexpr char kHex[] = "0123456789ABCDEF";
constexpr int kTimestampWrapMs = 60000;

int hex_value(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

// Parses `digits` hex characters; -1 when one is not a hex digit.
long parse_hex(const char* text, int digits) {
  long value = 0;
  for (int i = 0; i < digits; ++i) {
    const int digit = hex_value(text[i]);
    if (digit < 0) return -1;
    value = value << 4 | digit;
  }
  return value;
}

bool is_frame_start(char c) {
  return c == 't' || c == 'T' || c == 'r' || c == 'R';
}

speed_t baud_constant(int baud) {
  switch (baud) {
    case 9600: return B9600;
    case 19200: return B19200;
    case 38400: return B38400;
    case 57600: return B57600;
    case 115200: return B115200;
    case 230400: return B230400;
    case 460800: return B460800;
    case 500000: return B500000;
    case 921600: return B921600;
    case 1000000: return B1000000;
    case 2000000: return B2000000;
    case 3000000: return B3000000;
    default: return B0;
  }
}

std::string printable(const std::string& text) {
  std::string out;
  for (char c : text) {
    if (c == '\r') {
      out += "\\r";
    } else if (c == '\a') {
      out += "\\a";
    } else if (c < 0x20 || c > 0x7E) {
      out += '?';
    } else {
      out += c;
    }
  }
  return out;
}

}  // namespace

int slcan_bitrate_code(int bitrate) {
  for (int code = 0; code < 9; ++code)
    if (kBitrates[code] == bitrate) return code;
  return -1;
}

int slcan_bitrate_of_code(int code) {
  return code >= 0 && code < 9 ? kBitrates[code] : -1;
}

int encode_slcan_frame(const Frame& frame, int timestamp_ms, char* out) {
  if (frame.fd || frame.error || frame.size > 8) return -1;
  int at = 0;
  const int id_digits = frame.extended ? 8 : 3;
  out[at++] = frame.remote ? (frame.extended ? 'R' : 'r') : (frame.extended ? 'T' : 't');
  for (int shift = 4 * (id_digits - 1); shift >= 0; shift -= 4)
    out[at++] = kHex[(frame.id >> shift) & 0xF];
  out[at++] = kHex[frame.size];
  if (!frame.remote) {
    for (int i = 0; i < frame.size; ++i) {
      out[at++] = kHex[frame.data[i] >> 4];
      out[at++] = kHex[frame.data[i] & 0xF];
    }
  }
  if (timestamp_ms >= 0) {
    const int ms = timestamp_ms % kTimestampWrapMs;
    for (int shift = 12; shift >= 0; shift -= 4) out[at++] = kHex[(ms >> shift) & 0xF];
  }
  return at;
}

bool decode_slcan_frame(const char* line, int length, Frame& frame, int& timestamp_ms) {
  if (length < 1 || !is_frame_start(line[0])) return false;
  const bool extended = line[0] == 'T' || line[0] == 'R';
  const bool remote = line[0] == 'r' || line[0] == 'R';
  const int id_digits = extended ? 8 : 3;
  if (length < 1 + id_digits + 1) return false;
  const long id = parse_hex(line + 1, id_digits);
  if (id < 0 || id > (extended ? 0x1FFFFFFF : 0x7FF)) return false;
  const int size = hex_value(line[1 + id_digits]);
  if (size < 0 || size > 8) return false;
  const int data_chars = remote ? 0 : 2 * size;
  const int body = 1 + id_digits + 1 + data_chars;
  if (length != body && length != body + 4) return false;
  Frame decoded;
  decoded.id = static_cast<std::uint32_t>(id);
  decoded.extended = extended;
  decoded.remote = remote;
  decoded.size = static_cast<std::uint8_t>(size);
  for (int i = 0; i < data_chars / 2; ++i) {
    const long byte = parse_hex(line + 1 + id_digits + 1 + 2 * i, 2);
    if (byte < 0) return false;
    decoded.data[i] = static_cast<std::uint8_t>(byte);
  }
  int stamp = -1;
  if (length == body + 4) {
    stamp = static_cast<int>(parse_hex(line + body, 4));
    if (stamp < 0) return false;
  }
  frame = decoded;
  timestamp_ms = stamp;
  return true;
}

SlcanTransport::SlcanTransport(const std::string& device, Options options)
    : name_("slcan:" + device), options_(options) {
  if (slcan_bitrate_code(options_.bitrate) < 0)
    throw Error(name_ + ": SLCAN has no code for bit rate " + std::to_string(options_.bitrate) +
                " bit/s (S0..S8: 10k 20k 50k 100k 125k 250k 500k 800k 1M)");
  const speed_t baud = baud_constant(options_.serial_baud);
  if (baud == B0)
    throw Error(name_ + ": unsupported serial baud rate " + std::to_string(options_.serial_baud));
  fd_ = ::open(device.c_str(), O_RDWR | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
  if (fd_ < 0) throw Error(name_ + ": cannot open " + device + ": " + std::strerror(errno));
  termios settings{};
  if (::tcgetattr(fd_, &settings) < 0) {
    const int error_number = errno;
    ::close(fd_);
    throw Error(name_ + ": " + device +
                " is not a serial device (tcgetattr: " + std::strerror(error_number) + ")");
  }
  ::cfmakeraw(&settings);
  settings.c_cflag |= CLOCAL | CREAD;
  settings.c_cc[VMIN] = 0;
  settings.c_cc[VTIME] = 0;
  ::cfsetispeed(&settings, baud);
  ::cfsetospeed(&settings, baud);
  if (::tcsetattr(fd_, TCSANOW, &settings) < 0) {
    const int error_number = errno;
    ::close(fd_);
    throw Error(name_ + ": cannot set raw mode on " + device + ": " + std::strerror(error_number));
  }
  ::tcflush(fd_, TCIOFLUSH);
  try {
    open_channel();
  } catch (...) {
    ::close(fd_);
    throw;
  }
}

SlcanTransport::SlcanTransport(int fd, const std::string& label, Options options)
    : name_("slcan:" + label), options_(options), fd_(fd) {
  if (fd_ < 0) throw Error(name_ + ": invalid file descriptor");
  try {
    if (slcan_bitrate_code(options_.bitrate) < 0)
      throw Error(name_ + ": SLCAN has no code for bit rate " + std::to_string(options_.bitrate) +
                  " bit/s");
    struct stat status {};
    fd_is_socket_ = ::fstat(fd_, &status) == 0 && S_ISSOCK(status.st_mode);
    const int flags = ::fcntl(fd_, F_GETFL);
    if (flags < 0 || ::fcntl(fd_, F_SETFL, flags | O_NONBLOCK) < 0)
      throw Error(name_ + ": fcntl(O_NONBLOCK) failed: " + std::strerror(errno));
    termios settings{};
    if (::tcgetattr(fd_, &settings) == 0) {  // a tty: raw mode; sockets and pipes as they are
      ::cfmakeraw(&settings);
      settings.c_cc[VMIN] = 0;
      settings.c_cc[VTIME] = 0;
      ::tcsetattr(fd_, TCSANOW, &settings);
    }
    open_channel();
  } catch (...) {
    ::close(fd_);
    throw;
  }
}

SlcanTransport::~SlcanTransport() {
  if (open_) write_all("C\r", 2, 0.1);
  ::close(fd_);
}

void SlcanTransport::open_channel() {
  // Terminate whatever a previous user left half-typed, then forget the answers.
  write_all("\r\r\r", 3, options_.command_timeout_s);
  bool closed = false;
  const double drain_until = monotonic_time_s() + 0.02;
  while (next_line(drain_until, closed) != LineKind::None && !closed) {
  }
  read_begin_ = read_end_ = 0;
  partial_length_ = 0;
  line_overflow_ = false;
  try {
    command("C");  // refused (BEL) by adapters whose channel is already closed: fine
  } catch (const Error&) {
  }
  command(std::string("S") + static_cast<char>('0' + slcan_bitrate_code(options_.bitrate)));
  if (options_.timestamps) {
    command("Z1");
  } else {
    try {
      command("Z0");  // adapters without timestamps (CANable firmware) refuse it: fine
    } catch (const Error&) {
    }
  }
  command("O");
  open_ = true;
}

ssize_t SlcanTransport::write_some(const char* bytes, int length) {
  // A socket whose peer has gone would raise SIGPIPE on write(); send() can be told not to.
  if (fd_is_socket_) return ::send(fd_, bytes, static_cast<size_t>(length), MSG_NOSIGNAL);
  return ::write(fd_, bytes, static_cast<size_t>(length));
}

bool SlcanTransport::write_all(const char* bytes, int length, double timeout_s) {
  const double deadline = monotonic_time_s() + timeout_s;
  int done = 0;
  while (done < length) {
    const ssize_t written = write_some(bytes + done, length - done);
    if (written > 0) {
      done += static_cast<int>(written);
      continue;
    }
    if (written < 0 && errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR) return false;
    const double left = deadline - monotonic_time_s();
    if (left <= 0) return false;
    pollfd waiting{fd_, POLLOUT, 0};
    ::poll(&waiting, 1, std::max(1, static_cast<int>(left * 1000)));
  }
  return true;
}

SlcanTransport::LineKind SlcanTransport::take_buffered_line() {
  while (read_begin_ < read_end_) {
    const char c = read_buffer_[read_begin_++];
    if (c == '\n') continue;  // adapters that end lines with "\r\n"
    if (c == '\a') {
      if (partial_length_ > 0 || line_overflow_) ++counters_.malformed;
      partial_length_ = 0;
      line_overflow_ = false;
      return LineKind::Bell;
    }
    if (c == '\r') {
      const bool overflow = line_overflow_;
      line_length_ = partial_length_;
      partial_length_ = 0;
      line_overflow_ = false;
      if (overflow) {
        ++counters_.malformed;
        continue;
      }
      return LineKind::Line;
    }
    // A frame line holds only hex digits after its first character, so a frame start inside
    // a line means what came before was garbage: resynchronise on it.
    if (is_frame_start(c) && (partial_length_ > 0 || line_overflow_)) {
      ++counters_.malformed;
      partial_length_ = 0;
      line_overflow_ = false;
    }
    if (partial_length_ < kLineCapacity) {
      line_[partial_length_++] = c;
    } else {
      line_overflow_ = true;
    }
  }
  read_begin_ = read_end_ = 0;
  return LineKind::None;
}

SlcanTransport::LineKind SlcanTransport::next_line(double deadline_s, bool& closed) {
  closed = false;
  for (;;) {
    const LineKind kind = take_buffered_line();
    if (kind != LineKind::None) return kind;
    const double left = deadline_s - monotonic_time_s();
    pollfd waiting{fd_, POLLIN, 0};
    timespec timeout{};
    if (left > 0) {
      const double bounded = std::min(left, 1e6);
      timeout.tv_sec = static_cast<time_t>(bounded);
      timeout.tv_nsec = static_cast<long>((bounded - static_cast<double>(timeout.tv_sec)) * 1e9);
    }
    const int ready = ::ppoll(&waiting, 1, &timeout, nullptr);
    if (ready < 0 && errno != EINTR) {
      closed = true;
      return LineKind::None;
    }
    if (ready > 0) {
      if (!(waiting.revents & POLLIN) && (waiting.revents & (POLLHUP | POLLERR | POLLNVAL))) {
        closed = true;
        return LineKind::None;
      }
      const ssize_t got = ::read(fd_, read_buffer_, kReadBufferSize);
      if (got > 0) {
        read_begin_ = 0;
        read_end_ = static_cast<int>(got);
        continue;
      }
      if (got == 0 || (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR)) {
        closed = true;
        return LineKind::None;
      }
    }
    if (left <= 0) return LineKind::None;
  }
}

double SlcanTransport::unwrap_timestamp(int timestamp_ms) {
  if (last_timestamp_ms_ >= 0 && timestamp_ms < last_timestamp_ms_) ++timestamp_wraps_;
  last_timestamp_ms_ = timestamp_ms;
  return (static_cast<double>(timestamp_wraps_) * kTimestampWrapMs + timestamp_ms) * 1e-3;
}

std::string SlcanTransport::command(const std::string& text) {
  if (text.empty() || text.find_first_of("\r\a") != std::string::npos)
    throw Error(name_ + ": bad SLCAN command '" + printable(text) + "'");
  const std::string line = text + "\r";
  if (!write_all(line.data(), static_cast<int>(line.size()), options_.command_timeout_s))
    throw Error(name_ + ": cannot write command '" + text +
                "': " + (errno ? std::strerror(errno) : "timeout"));
  const double deadline = monotonic_time_s() + options_.command_timeout_s;
  for (;;) {
    bool closed = false;
    const LineKind kind = next_line(deadline, closed);
    if (closed) throw Error(name_ + ": the device closed while waiting for '" + text + "'");
    if (kind == LineKind::None)
      throw Error(name_ + ": no answer to command '" + text + "' within " +
                  std::to_string(options_.command_timeout_s) + " s (is this an SLCAN adapter?)");
    if (kind == LineKind::Bell)
      throw Error(name_ + ": the adapter refused command '" + text + "' (BEL reply)");
    const bool transmit_ack = line_length_ == 1 && (line_[0] == 'z' || line_[0] == 'Z');
    if (transmit_ack || (line_length_ > 0 && is_frame_start(line_[0]))) continue;
    return std::string(line_, line_length_);
  }
}

TransportStatus SlcanTransport::send(const Frame& frame) {
  if (frame.fd || frame.error) {
    last_error_ = name_ + (frame.fd ? ": SLCAN carries classic CAN only, not CAN FD"
                                    : ": error frames cannot be sent");
    return TransportStatus::Error;
  }
  try {
    validate(frame);
  } catch (const Error& e) {
    last_error_ = name_ + ": " + e.what();
    return TransportStatus::Error;
  }
  char line[40];
  const int length = encode_slcan_frame(frame, -1, line);
  line[length] = '\r';
  const ssize_t written = write_some(line, length + 1);
  if (written == length + 1) {
    ++counters_.frames_sent;
    return TransportStatus::Ok;
  }
  if (written < 0) {
    if (errno == EAGAIN || errno == EWOULDBLOCK) {
      ++counters_.tx_overruns;
      return TransportStatus::WouldBlock;
    }
    last_error_ = name_ + ": write failed: " + std::strerror(errno);
    return errno == EIO || errno == EPIPE ? TransportStatus::Closed : TransportStatus::Error;
  }
  // Partial write: finish the line, or the adapter would see a corrupt command.
  if (write_all(line + written, length + 1 - static_cast<int>(written), 0.05)) {
    ++counters_.frames_sent;
    return TransportStatus::Ok;
  }
  last_error_ = name_ + ": the adapter stopped reading (write stalled mid-frame)";
  return TransportStatus::Error;
}

TransportStatus SlcanTransport::receive(Frame& frame, double timeout_s) {
  const double deadline = monotonic_time_s() + std::max(0.0, timeout_s);
  for (;;) {
    bool closed = false;
    const LineKind kind = next_line(deadline, closed);
    if (closed) {
      last_error_ = name_ + ": the device closed";
      return TransportStatus::Closed;
    }
    if (kind == LineKind::None) return TransportStatus::Timeout;
    if (kind == LineKind::Bell) {
      ++counters_.adapter_errors;
      last_error_ = name_ + ": the adapter answered BEL (a transmit was refused)";
      return TransportStatus::Error;
    }
    if (line_length_ == 0) continue;                                          // OK answer
    if (line_length_ == 1 && (line_[0] == 'z' || line_[0] == 'Z')) continue;  // transmit ack
    int timestamp_ms = -1;
    if (!decode_slcan_frame(line_, line_length_, frame, timestamp_ms)) {
      ++counters_.malformed;
      continue;
    }
    frame.timestamp = timestamp_ms >= 0 ? unwrap_timestamp(timestamp_ms) : monotonic_time_s();
    ++counters_.frames_received;
    return TransportStatus::Ok;
  }
}

}  // namespace trajcal::can
