#include "hardware/slcan_emulator.hpp"

#include <fcntl.h>
#include <poll.h>
#include <stdlib.h>
#include <termios.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstring>

#include "hardware/slcan.hpp"
#include "problems/error.hpp"

namespace trajcal::can {

SlcanEmulator::SlcanEmulator(std::shared_ptr<VirtualBus> bus)
    : SlcanEmulator(std::move(bus), Options{}) {}

SlcanEmulator::SlcanEmulator(std::shared_ptr<VirtualBus> bus, Options options)
    : bus_(std::move(bus)), options_(options) {
  if (!bus_) throw Error("SLCAN emulator: no virtual bus given");
  const auto fail = [this](const std::string& what) {
    const std::string message = "SLCAN emulator: " + what + ": " + std::strerror(errno);
    for (int fd : {master_, slave_, wake_pipe_[0], wake_pipe_[1]})
      if (fd >= 0) ::close(fd);
    throw Error(message);
  };
  master_ = ::posix_openpt(O_RDWR | O_NOCTTY | O_CLOEXEC);
  if (master_ < 0) fail("posix_openpt");
  if (::grantpt(master_) < 0) fail("grantpt");
  if (::unlockpt(master_) < 0) fail("unlockpt");
  char path[128];
  if (::ptsname_r(master_, path, sizeof path) != 0) fail("ptsname");
  slave_path_ = path;
  slave_ = ::open(path, O_RDWR | O_NOCTTY | O_CLOEXEC);
  if (slave_ < 0) fail("open " + slave_path_);
  termios settings{};
  if (::tcgetattr(slave_, &settings) < 0) fail("tcgetattr");
  ::cfmakeraw(&settings);  // no echo, no CR/NL translation: SLCAN lines end in '\r'
  if (::tcsetattr(slave_, TCSANOW, &settings) < 0) fail("tcsetattr");
  if (::pipe2(wake_pipe_, O_CLOEXEC | O_NONBLOCK) < 0) fail("pipe2");
  const int flags = ::fcntl(master_, F_GETFL);
  if (flags < 0 || ::fcntl(master_, F_SETFL, flags | O_NONBLOCK) < 0) fail("fcntl");
  endpoint_ = bus_->open_endpoint("slcan-emulator");
  host_thread_ = std::thread([this] { serve_host(); });
  bus_thread_ = std::thread([this] { serve_bus(); });
}

SlcanEmulator::~SlcanEmulator() {
  stop_ = true;
  const char wake = 1;
  [[maybe_unused]] const ssize_t ignored = ::write(wake_pipe_[1], &wake, 1);
  host_thread_.join();
  bus_thread_.join();
  for (int fd : {master_, slave_, wake_pipe_[0], wake_pipe_[1]}) ::close(fd);
}

void SlcanEmulator::write_to_host(const char* bytes, size_t length) {
  std::lock_guard<std::mutex> lock(write_mutex_);
  size_t done = 0;
  int stalls = 0;
  while (done < length && !stop_) {
    const ssize_t written = ::write(master_, bytes + done, length - done);
    if (written > 0) {
      done += static_cast<size_t>(written);
      continue;
    }
    if (written < 0 && errno != EAGAIN && errno != EINTR) return;
    if (++stalls > 1000) return;  // nobody reads the pty for ~1 s: drop, like a full adapter
    pollfd waiting{master_, POLLOUT, 0};
    ::poll(&waiting, 1, 1);
  }
}

void SlcanEmulator::inject_to_host(const std::string& bytes) {
  write_to_host(bytes.data(), bytes.size());
}

void SlcanEmulator::serve_host() {
  std::string line;
  char buffer[512];
  while (!stop_) {
    pollfd waiting[2] = {{master_, POLLIN, 0}, {wake_pipe_[0], POLLIN, 0}};
    if (::poll(waiting, 2, 200) <= 0) continue;
    if (waiting[1].revents) break;
    if (!(waiting[0].revents & POLLIN)) {
      ::poll(nullptr, 0, 10);  // hang-up while no host has the slave open: wait for one
      continue;
    }
    const ssize_t got = ::read(master_, buffer, sizeof buffer);
    if (got <= 0) continue;
    for (ssize_t i = 0; i < got; ++i) {
      const char c = buffer[i];
      if (c == '\r') {
        handle_command(line);
        line.clear();
      } else if (c != '\n' && line.size() < 256) {
        line += c;
      }
    }
  }
}

void SlcanEmulator::handle_command(const std::string& line) {
  static const char kOk[] = "\r";
  static const char kBell[] = "\a";
  const auto ok = [this] { write_to_host(kOk, 1); };
  const auto refuse = [this] {
    ++commands_refused_;
    write_to_host(kBell, 1);
  };
  if (line.empty()) return;  // "\r" flushes a half-typed command
  const char command = line[0];
  switch (command) {
    case 'C':
      if (line.size() != 1 || !open_) return refuse();
      open_ = false;
      return ok();
    case 'S': {
      const int code = line.size() == 2 ? line[1] - '0' : -1;
      if (open_ || slcan_bitrate_of_code(code) < 0 || (options_.refused_bitrate_codes >> code & 1u))
        return refuse();
      bitrate_ = slcan_bitrate_of_code(code);
      return ok();
    }
    case 'O':
    case 'L':
      if (line.size() != 1 || open_) return refuse();
      open_ = true;
      return ok();
    case 'Z':
      if (line.size() != 2 || (line[1] != '0' && line[1] != '1') || open_) return refuse();
      timestamps_ = line[1] == '1';
      return ok();
    case 'V': return write_to_host("V1013\r", 6);
    case 'v': return write_to_host("vEMU1\r", 6);
    case 'N': return write_to_host("NTRJC\r", 6);
    case 'F': return write_to_host("F00\r", 4);
    case 't':
    case 'T':
    case 'r':
    case 'R': {
      Frame frame;
      int timestamp_ms = -1;
      if (!open_ ||
          !decode_slcan_frame(line.data(), static_cast<int>(line.size()), frame, timestamp_ms) ||
          timestamp_ms >= 0)
        return refuse();
      if (endpoint_->send(frame) != TransportStatus::Ok) return refuse();
      ++frames_to_bus_;
      const bool extended = command == 'T' || command == 'R';
      return write_to_host(extended ? "Z\r" : "z\r", 2);
    }
    default: return refuse();
  }
}

void SlcanEmulator::serve_bus() {
  Frame frame;
  char line[48];
  while (!stop_) {
    if (endpoint_->receive(frame, 0.05) != TransportStatus::Ok) continue;
    if (!open_) continue;  // a closed channel does not receive
    int timestamp_ms = -1;
    if (timestamps_) {
      const double ms = std::fmod(std::round(frame.timestamp * 1000.0), 60000.0);
      timestamp_ms = static_cast<int>(ms < 0 ? ms + 60000.0 : ms);
    }
    const int length = encode_slcan_frame(frame, timestamp_ms, line);
    if (length < 0) continue;  // FD and error frames do not exist on SLCAN
    line[length] = '\r';
    write_to_host(line, static_cast<size_t>(length) + 1);
    ++frames_to_host_;
  }
}

}  // namespace trajcal::can
