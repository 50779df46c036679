#pragma once
// SocketCAN raw socket transport (Linux PF_CAN / CAN_RAW). The bit rate is a property of the
// interface (`ip link set can0 type can bitrate 1000000`), not of the socket. Error frames are
// received (CAN_RAW_ERR_FILTER, all classes) and returned with frame.error set; the bus-off
// error frame (CAN_ERR_BUSOFF) is returned with status BusOff, and send returns BusOff while
// the kernel refuses frames (ENETDOWN) until the controller reports CAN_ERR_RESTARTED.
// Receive timestamps: the kernel's (SO_TIMESTAMP, CLOCK_REALTIME, as candump prints them).
// On a kernel without CAN support the constructor throws trajcal::Error saying so.
#include <string>

#include "hardware/can_transport.hpp"

namespace trajcal::can {

class SocketCanTransport final : public Transport {
 public:
  struct Options {
    bool fd = false;           // CAN_RAW_FD_FRAMES (the interface must have the CAN FD MTU)
    bool receive_own = false;  // CAN_RAW_RECV_OWN_MSGS
    bool error_frames = true;  // CAN_RAW_ERR_FILTER = CAN_ERR_MASK
  };

  explicit SocketCanTransport(const std::string& interface);
  SocketCanTransport(const std::string& interface, Options options);
  ~SocketCanTransport() override;
  SocketCanTransport(const SocketCanTransport&) = delete;
  SocketCanTransport& operator=(const SocketCanTransport&) = delete;

  TransportStatus send(const Frame& frame) override;
  TransportStatus receive(Frame& frame, double timeout_s) override;
  std::string name() const override { return name_; }
  const std::string& last_error() const override { return last_error_; }
  const TransportCounters& counters() const override { return counters_; }

  int fd() const { return socket_; }

 private:
  TransportStatus fail(const char* what, int error_number);

  std::string name_;
  Options options_;
  int socket_ = -1;
  bool bus_off_ = false;
  std::string last_error_;
  TransportCounters counters_;
};

}  // namespace trajcal::can
