#pragma once
// One interface for every CAN transport (virtual bus, SocketCAN raw socket, SLCAN serial
// adapter). Transports are used from one thread at a time (the executor's 1 kHz loop): send
// and receive must not allocate once open.
#include <memory>
#include <string>

#include "hardware/can_frame.hpp"

namespace trajcal::can {

enum class TransportStatus {
  Ok,
  Timeout,     // receive: nothing arrived in time
  WouldBlock,  // send: the transmit queue is full
  BusOff,      // the controller went bus-off (or the adapter reported it)
  Closed,      // the other side / the device went away
  Error,       // anything else; see last_error()
};
const char* transport_status_name(TransportStatus status);

struct TransportCounters {
  long frames_sent = 0, frames_received = 0;
  long error_frames = 0;    // error frames received
  long malformed = 0;       // bytes / lines the transport could not decode (dropped)
  long tx_overruns = 0;     // WouldBlock returns
  long rx_overruns = 0;     // frames lost because the receive queue was full
  long adapter_errors = 0;  // error replies of an adapter (SLCAN BEL) outside a command
};

class Transport {
 public:
  virtual ~Transport() = default;
  virtual TransportStatus send(const Frame& frame) = 0;
  // Waits up to timeout_s (0 = poll) for one frame.
  virtual TransportStatus receive(Frame& frame, double timeout_s) = 0;
  virtual std::string name() const = 0;  // "virtual:bus0", "socketcan:can0", "slcan:/dev/ttyACM0"
  virtual const std::string& last_error() const = 0;
  virtual const TransportCounters& counters() const = 0;
};

// "sim" / "virtual:NAME", "socketcan:IFACE", "slcan:DEVICE[@BITRATE]". Throws trajcal::Error
// with a clear message when the URI is malformed or the transport cannot be opened (for
// SocketCAN on a kernel without CAN support: say so).
std::unique_ptr<Transport> open_transport(const std::string& uri, int bitrate = 1000000);

// [s] on CLOCK_MONOTONIC: the receive timestamps of the virtual bus and of SLCAN adapters
// without timestamps (SocketCAN uses the kernel's receive time, CLOCK_REALTIME).
double monotonic_time_s();

}  // namespace trajcal::can
