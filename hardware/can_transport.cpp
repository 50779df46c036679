#include "hardware/can_transport.hpp"

#include <time.h>

#include <cerrno>
#include <cstdlib>

#include "hardware/slcan.hpp"
#include "hardware/socketcan.hpp"
#include "hardware/virtual_bus.hpp"
#include "problems/error.hpp"

namespace trajcal::can {

const char* transport_status_name(TransportStatus status) {
  switch (status) {
    case TransportStatus::Ok: return "ok";
    case TransportStatus::Timeout: return "timeout";
    case TransportStatus::WouldBlock: return "would-block";
    case TransportStatus::BusOff: return "bus-off";
    case TransportStatus::Closed: return "closed";
    case TransportStatus::Error: return "error";
  }
  return "unknown";
}

double monotonic_time_s() {
  timespec now{};
  ::clock_gettime(CLOCK_MONOTONIC, &now);
  return static_cast<double>(now.tv_sec) + now.tv_nsec * 1e-9;
}

namespace {

const char* const kUriForms =
    "expected sim, virtual:NAME, socketcan:IFACE or slcan:DEVICE[@BITRATE]";

int parse_bitrate(const std::string& uri, const std::string& text) {
  errno = 0;
  char* end = nullptr;
  const long value = std::strtol(text.c_str(), &end, 10);
  if (text.empty() || *end != '\0' || errno != 0 || value <= 0 || value > 10000000)
    throw Error("CAN bus '" + uri + "': bit rate '" + text + "' is not a positive integer [bit/s]");
  return static_cast<int>(value);
}

}  // namespace

std::unique_ptr<Transport> open_transport(const std::string& uri, int bitrate) {
  if (uri == "sim") return VirtualBus::named("sim")->open_endpoint();
  const size_t colon = uri.find(':');
  if (colon == std::string::npos) throw Error("CAN bus '" + uri + "': unknown form; " + kUriForms);
  const std::string scheme = uri.substr(0, colon);
  const std::string rest = uri.substr(colon + 1);
  if (rest.empty()) throw Error("CAN bus '" + uri + "': nothing after '" + scheme + ":'");
  if (scheme == "virtual") return VirtualBus::named(rest)->open_endpoint();
  if (scheme == "socketcan") return std::make_unique<SocketCanTransport>(rest);
  if (scheme == "slcan") {
    SlcanTransport::Options options;
    options.bitrate = bitrate;
    std::string device = rest;
    const size_t at = rest.rfind('@');
    if (at != std::string::npos) {
      device = rest.substr(0, at);
      options.bitrate = parse_bitrate(uri, rest.substr(at + 1));
      if (device.empty()) throw Error("CAN bus '" + uri + "': no device before '@'");
    }
    return std::make_unique<SlcanTransport>(device, options);
  }
  throw Error("CAN bus '" + uri + "': unknown transport '" + scheme + "'; " + kUriForms);
}

}  // namespace trajcal::can
