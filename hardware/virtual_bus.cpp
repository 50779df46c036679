#include "hardware/virtual_bus.hpp"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <map>

#include "problems/error.hpp"

namespace trajcal::can {

struct VirtualBus::Endpoint {
  explicit Endpoint(int capacity) : ring(static_cast<size_t>(capacity)) {}
  std::vector<Frame> ring;  // guarded by the bus mutex, as are the fields below
  size_t head = 0, count = 0;
  long rx_overruns = 0;
  std::condition_variable arrived;
};

class VirtualBus::EndpointTransport final : public Transport {
 public:
  EndpointTransport(std::shared_ptr<VirtualBus> bus, std::unique_ptr<Endpoint> endpoint,
                    const std::string& label)
      : bus_(std::move(bus)),
        endpoint_(std::move(endpoint)),
        name_("virtual:" + bus_->name()),
        where_(label.empty() ? name_ : name_ + " (" + label + ")") {}
  ~EndpointTransport() override { bus_->detach(endpoint_.get()); }

  TransportStatus send(const Frame& frame) override {
    try {
      validate(frame);
    } catch (const Error& e) {
      invalid_frame_message_ = where_ + ": " + e.what();
      last_error_ = &invalid_frame_message_;
      return TransportStatus::Error;
    }
    const TransportStatus status = bus_->send_from(*endpoint_, frame);
    if (status == TransportStatus::Ok) ++counters_.frames_sent;
    if (status == TransportStatus::BusOff) last_error_ = &bus_off_message_;
    return status;
  }

  TransportStatus receive(Frame& frame, double timeout_s) override {
    const TransportStatus status =
        bus_->receive_into(*endpoint_, frame, timeout_s, counters_.rx_overruns);
    if (status == TransportStatus::Ok) {
      ++counters_.frames_received;
      if (frame.error) ++counters_.error_frames;
    }
    if (status == TransportStatus::BusOff) last_error_ = &bus_off_message_;
    return status;
  }

  std::string name() const override { return name_; }
  const std::string& last_error() const override { return *last_error_; }
  const TransportCounters& counters() const override { return counters_; }

 private:
  std::shared_ptr<VirtualBus> bus_;
  std::unique_ptr<Endpoint> endpoint_;
  std::string name_;
  std::string where_;  // name_ and the endpoint's label, for messages
  // send and receive may run on two threads at once (the SLCAN emulator does): they only
  // switch last_error_ between fixed messages, and touch disjoint counters.
  const std::string no_error_message_;
  const std::string bus_off_message_ = where_ + ": bus-off";
  std::string invalid_frame_message_;
  std::atomic<const std::string*> last_error_{&no_error_message_};
  TransportCounters counters_;
};

VirtualBus::VirtualBus(std::string name) : VirtualBus(std::move(name), Options{}) {}

VirtualBus::VirtualBus(std::string name, Options options)
    : name_(std::move(name)), options_(options) {
  if (options_.queue_capacity < 1)
    throw Error("virtual:" + name_ + ": queue_capacity must be >= 1, got " +
                std::to_string(options_.queue_capacity));
  if (options_.bitrate <= 0)
    throw Error("virtual:" + name_ + ": bitrate must be > 0 bit/s, got " +
                std::to_string(options_.bitrate));
}

VirtualBus::~VirtualBus() = default;

std::shared_ptr<VirtualBus> VirtualBus::named(const std::string& name) {
  static std::mutex registry_mutex;
  static std::map<std::string, std::shared_ptr<VirtualBus>> registry;
  std::lock_guard<std::mutex> lock(registry_mutex);
  auto& bus = registry[name];
  if (!bus) bus = std::make_shared<VirtualBus>(name);
  return bus;
}

std::unique_ptr<Transport> VirtualBus::open_endpoint(const std::string& endpoint_name) {
  std::shared_ptr<VirtualBus> self = weak_from_this().lock();
  if (!self)
    throw Error("virtual:" + name_ + ": a VirtualBus must be owned by a std::shared_ptr " +
                "(std::make_shared) to open endpoints");
  auto endpoint = std::make_unique<Endpoint>(options_.queue_capacity);
  {
    std::lock_guard<std::mutex> lock(mutex_);
    endpoints_.push_back(endpoint.get());
  }
  return std::make_unique<EndpointTransport>(std::move(self), std::move(endpoint), endpoint_name);
}

void VirtualBus::detach(Endpoint* endpoint) {
  std::lock_guard<std::mutex> lock(mutex_);
  endpoints_.erase(std::remove(endpoints_.begin(), endpoints_.end(), endpoint), endpoints_.end());
}

int VirtualBus::endpoint_count() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return static_cast<int>(endpoints_.size());
}

void VirtualBus::set_bus_off(bool bus_off) {
  std::lock_guard<std::mutex> lock(mutex_);
  bus_off_ = bus_off;
  for (Endpoint* endpoint : endpoints_) endpoint->arrived.notify_all();
}

bool VirtualBus::bus_off() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return bus_off_;
}

void VirtualBus::set_drop_probability(double probability, std::uint64_t seed) {
  if (!(probability >= 0.0 && probability <= 1.0))
    throw Error("virtual:" + name_ + ": drop probability must be in [0, 1], got " +
                std::to_string(probability));
  std::lock_guard<std::mutex> lock(mutex_);
  drop_probability_ = probability;
  drop_random_.seed(seed);
}

void VirtualBus::set_loopback(bool loopback) {
  std::lock_guard<std::mutex> lock(mutex_);
  options_.loopback = loopback;
}

long VirtualBus::frames_sent() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return frames_sent_;
}

long VirtualBus::frames_dropped() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return frames_dropped_;
}

double VirtualBus::bus_time_s() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return bus_time_s_;
}

TransportStatus VirtualBus::send_from(Endpoint& sender, const Frame& frame) {
  const double now = options_.timestamps == Timestamps::BusClock ? monotonic_time_s() : 0.0;
  const double bus_time = frame_time_s(frame, options_.bitrate, options_.data_bitrate);
  std::lock_guard<std::mutex> lock(mutex_);
  if (bus_off_) return TransportStatus::BusOff;
  ++frames_sent_;
  bus_time_s_ += bus_time;
  if (drop_probability_ > 0.0) {
    const double uniform = static_cast<double>(drop_random_() >> 11) * 0x1.0p-53;
    if (uniform < drop_probability_) {
      ++frames_dropped_;
      return TransportStatus::Ok;
    }
  }
  for (Endpoint* receiver : endpoints_) {
    if (receiver == &sender && !options_.loopback) continue;
    if (receiver->count == receiver->ring.size()) {
      ++receiver->rx_overruns;
      continue;
    }
    Frame& slot = receiver->ring[(receiver->head + receiver->count) % receiver->ring.size()];
    slot = frame;
    if (options_.timestamps == Timestamps::BusClock) slot.timestamp = now;
    ++receiver->count;
    receiver->arrived.notify_one();
  }
  return TransportStatus::Ok;
}

TransportStatus VirtualBus::receive_into(Endpoint& receiver, Frame& frame, double timeout_s,
                                         long& rx_overruns) {
  std::unique_lock<std::mutex> lock(mutex_);
  rx_overruns = receiver.rx_overruns;
  const auto ready = [&] { return bus_off_ || receiver.count > 0; };
  if (!ready() && timeout_s > 0.0) {
    timeout_s = std::min(timeout_s, 1e6);
    const auto deadline = std::chrono::steady_clock::now() +
                          std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                              std::chrono::duration<double>(timeout_s));
    receiver.arrived.wait_until(lock, deadline, ready);
  }
  rx_overruns = receiver.rx_overruns;
  if (bus_off_) return TransportStatus::BusOff;
  if (receiver.count == 0) return TransportStatus::Timeout;
  frame = receiver.ring[receiver.head];
  receiver.head = (receiver.head + 1) % receiver.ring.size();
  --receiver.count;
  return TransportStatus::Ok;
}

}  // namespace trajcal::can
