#pragma once
// The adapter side of SLCAN on a pseudo-terminal, bridged to a VirtualBus endpoint: a drive
// simulator on the virtual bus becomes reachable through "slcan:<slave_path()>", exactly as a
// USB-CAN adapter would make a real bus reachable. Two threads: one answers the commands
// arriving on the pty (C, S0..S8, O, L, Z0/Z1, V, N, F, t/T/r/R), one forwards the bus's frames
// to the pty while the channel is open (with the 4-digit timestamp after Z1).
#include <atomic>
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

#include "hardware/virtual_bus.hpp"

namespace trajcal::can {

class SlcanEmulator {
 public:
  struct Options {
    // Bit n set: "Sn" is answered with BEL (an adapter without that rate), for tests.
    std::uint32_t refused_bitrate_codes = 0;
  };

  explicit SlcanEmulator(std::shared_ptr<VirtualBus> bus);
  SlcanEmulator(std::shared_ptr<VirtualBus> bus, Options options);
  ~SlcanEmulator();  // stops and joins both threads, closes the pty
  SlcanEmulator(const SlcanEmulator&) = delete;
  SlcanEmulator& operator=(const SlcanEmulator&) = delete;

  const std::string& slave_path() const { return slave_path_; }  // e.g. "/dev/pts/3"

  // Writes raw bytes to the host as if the adapter had sent them (garbage injection).
  void inject_to_host(const std::string& bytes);

  bool channel_open() const { return open_; }
  int bitrate() const { return bitrate_; }  // [bit/s] last S command, 0 before any
  bool timestamps() const { return timestamps_; }
  long commands_refused() const { return commands_refused_; }  // BEL answers
  long frames_to_bus() const { return frames_to_bus_; }
  long frames_to_host() const { return frames_to_host_; }

 private:
  void serve_host();  // pty -> commands / bus
  void serve_bus();   // bus -> pty
  void handle_command(const std::string& line);
  void write_to_host(const char* bytes, size_t length);

  std::shared_ptr<VirtualBus> bus_;
  Options options_;
  std::unique_ptr<Transport> endpoint_;
  int master_ = -1;
  int slave_ = -1;  // held open so the master never sees a hang-up between host sessions
  int wake_pipe_[2] = {-1, -1};
  std::string slave_path_;
  std::mutex write_mutex_;
  std::atomic<bool> stop_{false};
  std::atomic<bool> open_{false};
  std::atomic<bool> timestamps_{false};
  std::atomic<int> bitrate_{0};
  std::atomic<long> commands_refused_{0}, frames_to_bus_{0}, frames_to_host_{0};
  std::thread host_thread_, bus_thread_;
};

}  // namespace trajcal::can
