#pragma once
// An in-process CAN bus: every frame sent by one endpoint is delivered to every other endpoint
// (and to the sender too with loopback). Thread-safe: each endpoint is a Transport used by one
// thread, endpoints of one bus run on different threads. Each endpoint has a fixed-capacity
// receive ring allocated when it is opened; a full ring drops the frame for that endpoint and
// counts it in its counters().rx_overruns. Faults for tests: bus-off, random frame loss.
#include <condition_variable>
#include <cstdint>
#include <memory>
#include <mutex>
#include <random>
#include <string>
#include <vector>

#include "hardware/can_transport.hpp"

namespace trajcal::can {

class VirtualBus : public std::enable_shared_from_this<VirtualBus> {
 public:
  enum class Timestamps {
    BusClock,    // frame.timestamp = send time [s] on CLOCK_MONOTONIC
    SenderTime,  // frame.timestamp as the sender set it (simulations, log replay)
  };
  struct Options {
    int queue_capacity = 4096;  // frames per endpoint receive ring
    bool loopback = false;      // the sender receives its own frames too
    Timestamps timestamps = Timestamps::BusClock;
    int bitrate = 1000000;  // [bit/s] only for bus_time_s()
    int data_bitrate = 0;   // [bit/s] FD data phase, <= 0: bitrate
  };

  explicit VirtualBus(std::string name = "bus");
  VirtualBus(std::string name, Options options);
  ~VirtualBus();
  VirtualBus(const VirtualBus&) = delete;
  VirtualBus& operator=(const VirtualBus&) = delete;

  // The process-wide bus of that name, created with default options on first use and kept
  // for the life of the process ("sim" and "virtual:NAME" of open_transport).
  static std::shared_ptr<VirtualBus> named(const std::string& name);

  // A new endpoint; endpoint_name labels it in last_error() (name() stays "virtual:BUS"). The bus
  // must be owned by a std::shared_ptr (std::make_shared); endpoints keep it alive.
  std::unique_ptr<Transport> open_endpoint(const std::string& endpoint_name = "");

  const std::string& name() const { return name_; }
  int endpoint_count() const;

  // Faults. While bus-off, send and receive return TransportStatus::BusOff (a waiting receive
  // wakes up). drop_probability in [0, 1]: each sent frame is lost for all receivers with
  // that probability, drawn from a generator seeded with `seed` (reproducible).
  void set_bus_off(bool bus_off);
  bool bus_off() const;
  void set_drop_probability(double probability, std::uint64_t seed = 1);
  void set_loopback(bool loopback);

  long frames_sent() const;     // frames accepted by send (dropped ones included)
  long frames_dropped() const;  // lost by the injected drop probability
  // [s] of bus time the sent frames took (worst-case stuffing, Options bit rates).
  double bus_time_s() const;

 private:
  struct Endpoint;
  class EndpointTransport;
  friend class EndpointTransport;

  TransportStatus send_from(Endpoint& sender, const Frame& frame);
  TransportStatus receive_into(Endpoint& receiver, Frame& frame, double timeout_s,
                               long& rx_overruns);
  void detach(Endpoint* endpoint);

  const std::string name_;
  Options options_;
  mutable std::mutex mutex_;
  std::vector<Endpoint*> endpoints_;
  bool bus_off_ = false;
  double drop_probability_ = 0.0;
  std::mt19937_64 drop_random_{1};
  long frames_sent_ = 0, frames_dropped_ = 0;
  double bus_time_s_ = 0.0;
};

}  // namespace trajcal::can
