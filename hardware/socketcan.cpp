#include "hardware/socketcan.hpp"

#include <linux/can.h>
#include <linux/can/error.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <poll.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <time.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstring>

#include "problems/error.hpp"

namespace trajcal::can {
namespace {

std::string errno_text(int error_number) {
  return std::strerror(error_number);
}

}  // namespace

SocketCanTransport::SocketCanTransport(const std::string& interface)
    : SocketCanTransport(interface, Options{}) {}

SocketCanTransport::SocketCanTransport(const std::string& interface, Options options)
    : name_("socketcan:" + interface), options_(options) {
  if (interface.empty() || interface.size() >= IFNAMSIZ)
    throw Error(name_ + ": the interface name must have 1.." + std::to_string(IFNAMSIZ - 1) +
                " characters");
  socket_ = ::socket(PF_CAN, SOCK_RAW | SOCK_NONBLOCK | SOCK_CLOEXEC, CAN_RAW);
  if (socket_ < 0) {
    const int error_number = errno;
    if (error_number == EAFNOSUPPORT || error_number == EPROTONOSUPPORT)
      throw Error(name_ + ": this kernel has no SocketCAN support (socket(PF_CAN) failed: " +
                  errno_text(error_number) + "); use --bus sim or slcan:DEVICE");
    throw Error(name_ + ": socket(PF_CAN, SOCK_RAW, CAN_RAW) failed: " + errno_text(error_number));
  }
  const auto close_and_throw = [this](const std::string& message) {
    ::close(socket_);
    socket_ = -1;
    throw Error(name_ + ": " + message);
  };

  ifreq request{};
  std::strncpy(request.ifr_name, interface.c_str(), IFNAMSIZ - 1);
  if (::ioctl(socket_, SIOCGIFINDEX, &request) < 0) {
    const int error_number = errno;
    if (error_number == ENODEV)
      close_and_throw("no CAN interface " + interface + " (create it with `ip link add dev " +
                      interface +
                      " type vcan` or plug in the adapter); use --bus sim or "
                      "slcan:DEVICE");
    close_and_throw("ioctl(SIOCGIFINDEX) failed: " + errno_text(error_number));
  }
  const int interface_index = request.ifr_ifindex;

  if (options_.fd) {
    if (::ioctl(socket_, SIOCGIFMTU, &request) < 0)
      close_and_throw("ioctl(SIOCGIFMTU) failed: " + errno_text(errno));
    if (request.ifr_mtu != CANFD_MTU)
      close_and_throw("interface " + interface + " is not CAN FD capable (MTU " +
                      std::to_string(request.ifr_mtu) + ")");
    const int enable = 1;
    if (::setsockopt(socket_, SOL_CAN_RAW, CAN_RAW_FD_FRAMES, &enable, sizeof enable) < 0)
      close_and_throw("setsockopt(CAN_RAW_FD_FRAMES) failed: " + errno_text(errno));
  }
  if (options_.error_frames) {
    const can_err_mask_t mask = CAN_ERR_MASK;
    if (::setsockopt(socket_, SOL_CAN_RAW, CAN_RAW_ERR_FILTER, &mask, sizeof mask) < 0)
      close_and_throw("setsockopt(CAN_RAW_ERR_FILTER) failed: " + errno_text(errno));
  }
  if (options_.receive_own) {
    const int enable = 1;
    if (::setsockopt(socket_, SOL_CAN_RAW, CAN_RAW_RECV_OWN_MSGS, &enable, sizeof enable) < 0)
      close_and_throw("setsockopt(CAN_RAW_RECV_OWN_MSGS) failed: " + errno_text(errno));
  }
  const int enable_timestamps = 1;
  ::setsockopt(socket_, SOL_SOCKET, SO_TIMESTAMP, &enable_timestamps, sizeof enable_timestamps);

  sockaddr_can address{};
  address.can_family = AF_CAN;
  address.can_ifindex = interface_index;
  if (::bind(socket_, reinterpret_cast<sockaddr*>(&address), sizeof address) < 0)
    close_and_throw("bind failed: " + errno_text(errno));
}

SocketCanTransport::~SocketCanTransport() {
  if (socket_ >= 0) ::close(socket_);
}

TransportStatus SocketCanTransport::fail(const char* what, int error_number) {
  last_error_ = name_;
  last_error_ += ": ";
  last_error_ += what;
  last_error_ += ": ";
  last_error_ += std::strerror(error_number);
  return TransportStatus::Error;
}

TransportStatus SocketCanTransport::send(const Frame& frame) {
  try {
    validate(frame);
  } catch (const Error& e) {
    last_error_ = name_ + ": " + e.what();
    return TransportStatus::Error;
  }
  if (frame.error) {
    last_error_ = name_ + ": error frames cannot be sent";
    return TransportStatus::Error;
  }
  if (frame.fd && !options_.fd) {
    last_error_ = name_ + ": CAN FD frame on a socket opened without FD";
    return TransportStatus::Error;
  }
  canfd_frame raw{};
  raw.can_id = frame.id;
  if (frame.extended) raw.can_id |= CAN_EFF_FLAG;
  if (frame.remote) raw.can_id |= CAN_RTR_FLAG;
  raw.len = frame.size;
  if (frame.fd && frame.bitrate_switch) raw.flags |= CANFD_BRS;
  if (!frame.remote) std::memcpy(raw.data, frame.data.data(), frame.size);
  const size_t bytes = frame.fd ? CANFD_MTU : CAN_MTU;
  const ssize_t written = ::write(socket_, &raw, bytes);
  if (written == static_cast<ssize_t>(bytes)) {
    ++counters_.frames_sent;
    return TransportStatus::Ok;
  }
  if (written < 0 && (errno == EAGAIN || errno == EWOULDBLOCK || errno == ENOBUFS)) {
    ++counters_.tx_overruns;
    return TransportStatus::WouldBlock;
  }
  if (written < 0 && errno == ENETDOWN) {
    last_error_ = name_ + (bus_off_ ? ": bus-off" : ": the interface is down");
    return bus_off_ ? TransportStatus::BusOff : TransportStatus::Closed;
  }
  if (written < 0) return fail("write failed", errno);
  last_error_ = name_ + ": short write";
  return TransportStatus::Error;
}

TransportStatus SocketCanTransport::receive(Frame& frame, double timeout_s) {
  pollfd waiting{socket_, POLLIN, 0};
  timeout_s = std::clamp(timeout_s, 0.0, 1e6);
  timespec timeout{};
  timeout.tv_sec = static_cast<time_t>(timeout_s);
  timeout.tv_nsec = static_cast<long>((timeout_s - std::floor(timeout_s)) * 1e9);
  const int ready = ::ppoll(&waiting, 1, &timeout, nullptr);
  if (ready < 0) {
    if (errno == EINTR) return TransportStatus::Timeout;
    return fail("poll failed", errno);
  }
  if (ready == 0) return TransportStatus::Timeout;
  if (waiting.revents & (POLLHUP | POLLERR | POLLNVAL)) {
    if (!(waiting.revents & POLLIN)) {
      last_error_ = name_ + ": the interface went away";
      return TransportStatus::Closed;
    }
  }

  canfd_frame raw{};
  iovec buffer{&raw, sizeof raw};
  alignas(cmsghdr) char control[CMSG_SPACE(sizeof(timeval))];
  msghdr message{};
  message.msg_iov = &buffer;
  message.msg_iovlen = 1;
  message.msg_control = control;
  message.msg_controllen = sizeof control;
  const ssize_t bytes = ::recvmsg(socket_, &message, MSG_DONTWAIT);
  if (bytes < 0) {
    if (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) return TransportStatus::Timeout;
    if (errno == ENETDOWN) {
      last_error_ = name_ + ": the interface is down";
      return TransportStatus::Closed;
    }
    return fail("recvmsg failed", errno);
  }
  if (bytes != CAN_MTU && bytes != CANFD_MTU) {
    ++counters_.malformed;
    last_error_ = name_ + ": unexpected read of " + std::to_string(bytes) + " bytes";
    return TransportStatus::Error;
  }

  frame = Frame{};
  timespec now{};
  ::clock_gettime(CLOCK_REALTIME, &now);  // if the kernel gave no timestamp: same clock
  frame.timestamp = static_cast<double>(now.tv_sec) + now.tv_nsec * 1e-9;
  for (cmsghdr* header = CMSG_FIRSTHDR(&message); header != nullptr;
       header = CMSG_NXTHDR(&message, header)) {
    if (header->cmsg_level == SOL_SOCKET && header->cmsg_type == SO_TIMESTAMP) {
      timeval stamp;
      std::memcpy(&stamp, CMSG_DATA(header), sizeof stamp);
      frame.timestamp = stamp.tv_sec + stamp.tv_usec * 1e-6;
    }
  }
  frame.fd = bytes == CANFD_MTU;
  frame.size = std::min<std::uint8_t>(raw.len, frame.fd ? CANFD_MAX_DLEN : CAN_MAX_DLEN);
  std::memcpy(frame.data.data(), raw.data, frame.size);
  if (raw.can_id & CAN_ERR_FLAG) {
    frame.error = true;
    frame.id = raw.can_id & CAN_ERR_MASK;
    frame.fd = false;
    ++counters_.error_frames;
    ++counters_.frames_received;
    if (frame.id & CAN_ERR_RESTARTED) bus_off_ = false;
    if (frame.id & CAN_ERR_BUSOFF) {
      bus_off_ = true;
      last_error_ = name_ + ": bus-off (error frame)";
      return TransportStatus::BusOff;
    }
    return TransportStatus::Ok;
  }
  frame.extended = (raw.can_id & CAN_EFF_FLAG) != 0;
  frame.remote = !frame.fd && (raw.can_id & CAN_RTR_FLAG) != 0;
  frame.id = raw.can_id & (frame.extended ? CAN_EFF_MASK : CAN_SFF_MASK);
  frame.bitrate_switch = frame.fd && (raw.flags & CANFD_BRS) != 0;
  if (frame.remote) frame.data.fill(0);
  ++counters_.frames_received;
  return TransportStatus::Ok;
}

}  // namespace trajcal::can
