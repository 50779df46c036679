// hardware/slcan and hardware/slcan_emulator: the encoder / decoder, then the transport
// against the emulated adapter on a real pseudo-terminal, bridged to a virtual bus.
#include "hardware/slcan.hpp"

#include <gtest/gtest.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cstring>
#include <random>
#include <string>
#include <thread>

#include "hardware/slcan_emulator.hpp"
#include "hardware/virtual_bus.hpp"
#include "problems/error.hpp"
#include "tests/support/temp_dir.hpp"

namespace trajcal::can {
namespace {

using trajcal::test::error_message_of;

constexpr double kGenerousWait_s = 2.0;

std::string encoded(const Frame& frame, int timestamp_ms = -1) {
  char line[40];
  const int length = encode_slcan_frame(frame, timestamp_ms, line);
  return length < 0 ? "<none>" : std::string(line, length);
}

Frame classic(std::uint32_t id, std::initializer_list<int> bytes, bool extended = false) {
  Frame frame;
  frame.id = id;
  frame.extended = extended;
  for (int byte : bytes) frame.data[frame.size++] = static_cast<std::uint8_t>(byte);
  return frame;
}

Frame remote(std::uint32_t id, int size, bool extended = false) {
  Frame frame;
  frame.id = id;
  frame.extended = extended;
  frame.remote = true;
  frame.size = static_cast<std::uint8_t>(size);
  return frame;
}

TEST(SlcanCodec, EncodesLawicelLines) {
  EXPECT_EQ(encoded(classic(0x123, {0xDE, 0xAD})), "t1232DEAD");
  EXPECT_EQ(encoded(classic(0x7FF, {})), "t7FF0");
  EXPECT_EQ(encoded(classic(0x1234567, {1, 2, 3}, true)), "T012345673010203");
  EXPECT_EQ(encoded(remote(0x10, 8)), "r0108");
  EXPECT_EQ(encoded(remote(0x1FFFFFFF, 0, true)), "R1FFFFFFF0");
  EXPECT_EQ(encoded(classic(0x123, {0xAA}), 59999), "t1231AAEA5F");
  EXPECT_EQ(encoded(classic(0x123, {0xAA}), 60001), "t1231AA0001");  // wraps at 60000 ms
  Frame fd = classic(0x1, {});
  fd.fd = true;
  EXPECT_EQ(encoded(fd), "<none>");
}

TEST(SlcanCodec, DecodesAndRejectsMalformedLines) {
  Frame frame;
  int stamp = 0;
  const auto decode = [&](const std::string& line) {
    return decode_slcan_frame(line.data(), static_cast<int>(line.size()), frame, stamp);
  };
  ASSERT_TRUE(decode("T012345673010203"));
  EXPECT_TRUE(frame.extended);
  EXPECT_EQ(frame.id, 0x1234567u);
  EXPECT_EQ(frame.size, 3);
  EXPECT_EQ(frame.data[2], 3);
  EXPECT_EQ(stamp, -1);
  ASSERT_TRUE(decode("t1231aa1234"));
  EXPECT_EQ(frame.data[0], 0xAA);
  EXPECT_EQ(stamp, 0x1234);
  ASSERT_TRUE(decode("r0108"));
  EXPECT_TRUE(frame.remote);
  EXPECT_EQ(frame.size, 8);
  for (const char* bad : {"", "t", "t12", "t1239", "t1232DEA", "t1232DEADBE", "t8000",
                          "T2000000000", "x1230", "t12G0", "t1231ZZ", "t1231AA12", "r01080"}) {
    EXPECT_FALSE(decode(bad)) << bad;
  }
}

TEST(SlcanCodec, BitRateCodes) {
  EXPECT_EQ(slcan_bitrate_code(10000), 0);
  EXPECT_EQ(slcan_bitrate_code(125000), 4);
  EXPECT_EQ(slcan_bitrate_code(500000), 6);
  EXPECT_EQ(slcan_bitrate_code(800000), 7);
  EXPECT_EQ(slcan_bitrate_code(1000000), 8);
  EXPECT_EQ(slcan_bitrate_code(333333), -1);
  EXPECT_EQ(slcan_bitrate_of_code(5), 250000);
  EXPECT_EQ(slcan_bitrate_of_code(9), -1);
}

// An emulated adapter on a pty, a host transport on its slave side, and a peer on the bus.
struct Rig {
  explicit Rig(bool timestamps, VirtualBus::Options bus_options = VirtualBus::Options{})
      : bus(std::make_shared<VirtualBus>("slcan-test", bus_options)),
        emulator(bus),
        peer(bus->open_endpoint("peer")) {
    SlcanTransport::Options options;
    options.bitrate = 500000;
    options.timestamps = timestamps;
    host = std::make_unique<SlcanTransport>(emulator.slave_path(), options);
  }
  std::shared_ptr<VirtualBus> bus;
  SlcanEmulator emulator;
  std::unique_ptr<Transport> peer;
  std::unique_ptr<SlcanTransport> host;
};

TEST(SlcanTransport, OpensTheChannelWithTheRequestedBitRate) {
  Rig rig(false);
  EXPECT_TRUE(rig.emulator.channel_open());
  EXPECT_EQ(rig.emulator.bitrate(), 500000);
  EXPECT_FALSE(rig.emulator.timestamps());
  EXPECT_EQ(rig.host->name(), "slcan:" + rig.emulator.slave_path());
  rig.host.reset();  // the destructor closes the channel ("C")
  for (int i = 0; i < 200 && rig.emulator.channel_open(); ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  EXPECT_FALSE(rig.emulator.channel_open());
}

TEST(SlcanTransport, HostToBusStandardExtendedRemote) {
  Rig rig(false);
  const Frame frames[] = {classic(0x123, {1, 2, 3, 4, 5, 6, 7, 8}),
                          classic(0x18FF50E5, {0xCA, 0xFE}, true), remote(0x321, 4),
                          remote(0x1ABCDEF, 0, true), classic(0x000, {})};
  for (const Frame& frame : frames) ASSERT_EQ(rig.host->send(frame), TransportStatus::Ok);
  for (const Frame& sent : frames) {
    Frame got;
    ASSERT_EQ(rig.peer->receive(got, kGenerousWait_s), TransportStatus::Ok) << encoded(sent);
    EXPECT_EQ(got.id, sent.id);
    EXPECT_EQ(got.extended, sent.extended);
    EXPECT_EQ(got.remote, sent.remote);
    EXPECT_EQ(got.size, sent.size);
    EXPECT_EQ(got.data, sent.data);
  }
  EXPECT_EQ(rig.host->counters().frames_sent, 5);
  // The adapter's "z\r" / "Z\r" acknowledgements are consumed silently by receive.
  Frame none;
  EXPECT_EQ(rig.host->receive(none, 0.2), TransportStatus::Timeout);
  EXPECT_EQ(rig.host->counters().malformed, 0);
  EXPECT_EQ(rig.emulator.frames_to_bus(), 5);
}

TEST(SlcanTransport, BusToHostStandardExtendedRemote) {
  Rig rig(false);
  const Frame frames[] = {classic(0x7FF, {0xDE, 0xAD}), classic(0x1FFFFFFF, {9}, true),
                          remote(0x55, 8), remote(0x12345, 1, true)};
  const double before = monotonic_time_s();
  for (const Frame& frame : frames) ASSERT_EQ(rig.peer->send(frame), TransportStatus::Ok);
  for (const Frame& sent : frames) {
    Frame got;
    ASSERT_EQ(rig.host->receive(got, kGenerousWait_s), TransportStatus::Ok) << encoded(sent);
    EXPECT_EQ(got.id, sent.id);
    EXPECT_EQ(got.extended, sent.extended);
    EXPECT_EQ(got.remote, sent.remote);
    EXPECT_EQ(got.size, sent.size);
    EXPECT_EQ(got.data, sent.data);
    EXPECT_GE(got.timestamp, before);  // no adapter timestamps: host receive time
  }
  EXPECT_EQ(rig.host->counters().frames_received, 4);
}

TEST(SlcanTransport, AdapterTimestampsAreDecodedAndUnwrapped) {
  VirtualBus::Options keep;
  keep.timestamps = VirtualBus::Timestamps::SenderTime;  // the emulator stamps the sender's time
  Rig rig(true, keep);
  EXPECT_TRUE(rig.emulator.timestamps());
  Frame frame = classic(0x100, {1});
  for (double t : {12.345, 59.999, 61.002, 125.5}) {  // 61.002 s wraps the 60 s counter
    frame.timestamp = t;
    ASSERT_EQ(rig.peer->send(frame), TransportStatus::Ok);
  }
  Frame got;
  // 125.5 s shows as 5.5 s on the adapter's 60 s counter, only one wrap after 61.002 s: 65.5 s.
  const double expected[] = {12.345, 59.999, 61.002, 65.5};
  for (double t : expected) {
    ASSERT_EQ(rig.host->receive(got, kGenerousWait_s), TransportStatus::Ok);
    EXPECT_NEAR(got.timestamp, t, 1e-9);
    EXPECT_EQ(got.id, 0x100u);
  }
}

TEST(SlcanTransport, RefusedCommandIsAClearError) {
  auto bus = std::make_shared<VirtualBus>("slcan-refuse");
  SlcanEmulator::Options no_1m;
  no_1m.refused_bitrate_codes = 1u << 8;
  SlcanEmulator emulator(bus, no_1m);
  SlcanTransport::Options options;
  options.bitrate = 1000000;
  const std::string message =
      error_message_of([&] { SlcanTransport host(emulator.slave_path(), options); });
  EXPECT_NE(message.find("slcan:" + emulator.slave_path()), std::string::npos) << message;
  EXPECT_NE(message.find("refused command 'S8' (BEL reply)"), std::string::npos) << message;
  EXPECT_FALSE(emulator.channel_open());

  options.bitrate = 250000;
  SlcanTransport host(emulator.slave_path(), options);
  EXPECT_EQ(host.command("V"), "V1013");
  EXPECT_EQ(host.command("F"), "F00");
  const std::string bad = error_message_of([&] { host.command("Q"); });
  EXPECT_NE(bad.find("refused command 'Q' (BEL reply)"), std::string::npos) << bad;
  const std::string while_open = error_message_of([&] { host.command("S4"); });
  EXPECT_NE(while_open.find("refused command 'S4'"), std::string::npos) << while_open;
}

TEST(SlcanTransport, GarbageIsCountedAndTheNextFrameStillDecoded) {
  Rig rig(false);
  // A line of noise, noise without a terminator glued to a good frame, an overlong line, a
  // frame with a bad length, binary bytes, and a BEL (refused transmit).
  rig.emulator.inject_to_host("#!noise!#\r");  // no t/T/r/R in it: one malformed line
  rig.emulator.inject_to_host(std::string("\x01\xFF\x7F@@", 5) + "t1232BEEF\r");
  rig.emulator.inject_to_host(std::string(200, '5') + "\r");
  rig.emulator.inject_to_host("t1239\r");
  rig.emulator.inject_to_host("t12\r");
  Frame got;
  ASSERT_EQ(rig.host->receive(got, kGenerousWait_s), TransportStatus::Ok);
  EXPECT_EQ(got.id, 0x123u);
  EXPECT_EQ(got.size, 2);
  EXPECT_EQ(got.data[0], 0xBE);
  EXPECT_EQ(got.data[1], 0xEF);
  rig.emulator.inject_to_host("\a");
  ASSERT_EQ(rig.host->receive(got, kGenerousWait_s), TransportStatus::Error);
  EXPECT_NE(rig.host->last_error().find("BEL"), std::string::npos);
  EXPECT_EQ(rig.host->counters().adapter_errors, 1);
  ASSERT_EQ(rig.peer->send(classic(0x42, {0x01})), TransportStatus::Ok);
  ASSERT_EQ(rig.host->receive(got, kGenerousWait_s), TransportStatus::Ok);
  EXPECT_EQ(got.id, 0x42u);
  EXPECT_EQ(rig.host->counters().malformed, 5);
}

TEST(SlcanTransport, SurvivesRandomBytes) {
  Rig rig(false);
  std::mt19937 random(7);
  std::string noise(20000, '\0');
  for (char& c : noise) c = static_cast<char>(random() & 0xFF);
  rig.emulator.inject_to_host(noise);
  rig.emulator.inject_to_host("\rt7AB3C0FFEE\r");  // a marker frame after the noise
  Frame got;
  bool marker = false;
  for (int i = 0; i < 100000 && !marker; ++i) {
    const TransportStatus status = rig.host->receive(got, kGenerousWait_s);
    ASSERT_NE(status, TransportStatus::Timeout) << "the marker frame never arrived";
    ASSERT_NE(status, TransportStatus::Closed);
    marker = status == TransportStatus::Ok && got.id == 0x7AB && got.size == 3 &&
             got.data[0] == 0xC0 && got.data[2] == 0xEE;
  }
  EXPECT_TRUE(marker);
  EXPECT_GT(rig.host->counters().malformed, 0);
}

TEST(SlcanTransport, OpenTransportUriReachesTheVirtualBus) {
  auto bus = std::make_shared<VirtualBus>("slcan-uri");
  SlcanEmulator emulator(bus);
  auto peer = bus->open_endpoint("peer");
  auto host = open_transport("slcan:" + emulator.slave_path() + "@125000");
  EXPECT_EQ(emulator.bitrate(), 125000);
  EXPECT_EQ(host->name(), "slcan:" + emulator.slave_path());
  ASSERT_EQ(host->send(classic(0x601, {0x40, 0x00, 0x10, 0x00})), TransportStatus::Ok);
  Frame got;
  ASSERT_EQ(peer->receive(got, kGenerousWait_s), TransportStatus::Ok);
  EXPECT_EQ(got.id, 0x601u);
  ASSERT_EQ(peer->send(classic(0x581, {0x4B})), TransportStatus::Ok);
  ASSERT_EQ(host->receive(got, kGenerousWait_s), TransportStatus::Ok);
  EXPECT_EQ(got.id, 0x581u);
}

TEST(SlcanTransport, ManyFramesBothWaysInOrder) {
  Rig rig(false);
  constexpr int kFrames = 2000;
  std::thread bus_side([&] {
    for (int i = 0; i < kFrames; ++i) {
      Frame frame = classic(0x100, {});
      frame.size = 4;
      put_int32_be(frame.data.data(), i);
      EXPECT_EQ(rig.peer->send(frame), TransportStatus::Ok);
    }
  });
  int sent = 0, would_block = 0, to_host = 0, to_bus = 0;
  Frame got;
  const auto take_host = [&](double timeout_s) {
    if (rig.host->receive(got, timeout_s) != TransportStatus::Ok) return false;
    EXPECT_EQ(got.id, 0x100u);
    EXPECT_EQ(get_int32_be(got.data.data()), to_host);  // in order, none lost
    ++to_host;
    return true;
  };
  const auto take_bus = [&](double timeout_s) {
    if (rig.peer->receive(got, timeout_s) != TransportStatus::Ok) return false;
    EXPECT_EQ(got.id, 0x200u);
    EXPECT_EQ(get_int32_be(got.data.data()), to_bus);
    ++to_bus;
    return true;
  };
  while (sent < kFrames || to_host < kFrames || to_bus < kFrames) {
    bool progress = false;
    if (sent < kFrames) {
      Frame frame = classic(0x200, {});
      frame.size = 4;
      put_int32_be(frame.data.data(), sent);
      const TransportStatus status = rig.host->send(frame);
      ASSERT_TRUE(status == TransportStatus::Ok || status == TransportStatus::WouldBlock)
          << rig.host->last_error();
      if (status == TransportStatus::Ok) {
        ++sent;
        progress = true;
      } else {
        ++would_block;
      }
    }
    if (to_host < kFrames && take_host(0.0)) progress = true;
    if (to_bus < kFrames && take_bus(0.0)) progress = true;
    if (progress || sent < kFrames) continue;
    // Everything sent: wait (generously) for what is still in flight, stop when nothing comes.
    if (to_host < kFrames ? !take_host(kGenerousWait_s) : !take_bus(kGenerousWait_s)) break;
  }
  bus_side.join();
  EXPECT_EQ(to_host, kFrames);
  EXPECT_EQ(to_bus, kFrames);
  EXPECT_EQ(rig.host->counters().tx_overruns, would_block);
  EXPECT_EQ(rig.host->counters().malformed, 0);
}

TEST(SlcanTransport, RefusesWhatSlcanCannotCarry) {
  Rig rig(false);
  Frame fd = classic(0x1, {1});
  fd.fd = true;
  EXPECT_EQ(rig.host->send(fd), TransportStatus::Error);
  EXPECT_NE(rig.host->last_error().find("classic CAN only"), std::string::npos);
  EXPECT_EQ(rig.host->send(classic(0x800, {})), TransportStatus::Error);
  EXPECT_NE(rig.host->last_error().find("beyond 11 bits"), std::string::npos);
}

TEST(SlcanTransport, NoAnswerIsAClearError) {
  int pair[2];
  ASSERT_EQ(::socketpair(AF_UNIX, SOCK_STREAM, 0, pair), 0);
  SlcanTransport::Options options;
  options.command_timeout_s = 0.2;
  const std::string message =
      error_message_of([&] { SlcanTransport silent(pair[0], "silent", options); });
  EXPECT_NE(message.find("slcan:silent: no answer to command"), std::string::npos) << message;
  ::close(pair[1]);
}

TEST(SlcanTransport, DeviceClosingIsReported) {
  int pair[2];
  ASSERT_EQ(::socketpair(AF_UNIX, SOCK_STREAM, 0, pair), 0);
  const int adapter = pair[1];
  // A scripted adapter: answer every command with OK, then hang up.
  std::thread script([adapter] {
    char buffer[64];
    char previous = '\r';
    int answered = 0;
    while (answered < 4) {  // C, S, Z0, O (the flush "\r\r\r" gets no answer)
      const ssize_t got = ::read(adapter, buffer, sizeof buffer);
      if (got <= 0) break;
      for (ssize_t i = 0; i < got; ++i) {
        if (buffer[i] == '\r' && previous != '\r') {
          [[maybe_unused]] const ssize_t ignored = ::write(adapter, "\r", 1);
          ++answered;
        }
        previous = buffer[i];
      }
    }
  });
  SlcanTransport::Options options;
  options.command_timeout_s = kGenerousWait_s;
  SlcanTransport host(pair[0], "scripted", options);
  script.join();
  ::close(adapter);
  Frame got;
  EXPECT_EQ(host.receive(got, kGenerousWait_s), TransportStatus::Closed);
  EXPECT_NE(host.last_error().find("closed"), std::string::npos);
}

}  // namespace
}  // namespace trajcal::can
