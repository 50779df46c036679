// hardware/socketcan: on kernels without SocketCAN (the build machines) opening must fail with a
// message that says so; where a vcan0 exists, a loopback round trip between two sockets.
#include "hardware/socketcan.hpp"

#include <gtest/gtest.h>
#include <net/if.h>
#include <sys/socket.h>
#include <unistd.h>

#include <linux/can.h>

#include "problems/error.hpp"
#include "tests/support/temp_dir.hpp"

namespace trajcal::can {
namespace {

using trajcal::test::error_message_of;

bool kernel_has_socketcan() {
  const int probe = ::socket(PF_CAN, SOCK_RAW, CAN_RAW);
  if (probe < 0) return false;
  ::close(probe);
  return true;
}

bool has_message(const std::string& message, const std::string& part) {
  return message.find(part) != std::string::npos;
}

TEST(SocketCan, MissingSupportOrInterfaceIsAClearError) {
  const std::string message = error_message_of([] { SocketCanTransport transport("can0"); });
  if (kernel_has_socketcan() && if_nametoindex("can0") != 0)
    GTEST_SKIP() << "this machine has a real can0";
  EXPECT_TRUE(has_message(message, "socketcan:can0: "));
  EXPECT_TRUE(has_message(message, "this kernel has no SocketCAN support") ||
              has_message(message, "no CAN interface can0"))
      << message;
  EXPECT_TRUE(has_message(message, "--bus sim")) << message;
  if (!kernel_has_socketcan()) {
    EXPECT_TRUE(has_message(message, "socket(PF_CAN) failed")) << message;
  }
}

TEST(SocketCan, OpenTransportReportsTheSameError) {
  const std::string message = error_message_of([] { open_transport("socketcan:nosuchcan7"); });
  EXPECT_TRUE(has_message(message, "socketcan:nosuchcan7: ")) << message;
  EXPECT_TRUE(has_message(message, "this kernel has no SocketCAN support") ||
              has_message(message, "no CAN interface nosuchcan7"))
      << message;
}

TEST(SocketCan, RejectsOverlongInterfaceNames) {
  const std::string message =
      error_message_of([] { SocketCanTransport transport("an_interface_name_too_long"); });
  EXPECT_TRUE(has_message(message, "interface name must have")) << message;
}

TEST(SocketCan, LoopbackOnVcan0WhenAvailable) {
  if (!kernel_has_socketcan() || if_nametoindex("vcan0") == 0)
    GTEST_SKIP() << "no SocketCAN or no vcan0 on this machine (expected on the build machines)";
  SocketCanTransport sender("vcan0"), receiver("vcan0");
  Frame frame;
  frame.id = 0x1234567;
  frame.extended = true;
  frame.size = 3;
  frame.data = {0xDE, 0xAD, 0xBE};
  ASSERT_EQ(sender.send(frame), TransportStatus::Ok) << sender.last_error();
  Frame got;
  ASSERT_EQ(receiver.receive(got, 2.0), TransportStatus::Ok) << receiver.last_error();
  EXPECT_EQ(got.id, frame.id);
  EXPECT_TRUE(got.extended);
  EXPECT_EQ(got.size, 3);
  EXPECT_EQ(got.data[2], 0xBE);
  EXPECT_GT(got.timestamp, 0.0);
  Frame remote;
  remote.id = 0x12;
  remote.remote = true;
  remote.size = 2;
  ASSERT_EQ(sender.send(remote), TransportStatus::Ok);
  ASSERT_EQ(receiver.receive(got, 2.0), TransportStatus::Ok);
  EXPECT_TRUE(got.remote);
  EXPECT_EQ(got.size, 2);
  EXPECT_EQ(receiver.receive(got, 0.01), TransportStatus::Timeout);
}

}  // namespace
}  // namespace trajcal::can
