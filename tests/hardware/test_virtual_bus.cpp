// hardware/virtual_bus and the URI dispatch of hardware/can_transport.
#include "hardware/virtual_bus.hpp"

#include <gtest/gtest.h>

#include <atomic>
#include <thread>
#include <vector>

#include "hardware/can_transport.hpp"
#include "problems/error.hpp"
#include "tests/support/temp_dir.hpp"

namespace trajcal::can {
namespace {

using trajcal::test::error_message_of;

constexpr double kGenerousWait_s = 2.0;  // for frames that should arrive at once

Frame frame_with_id(std::uint32_t id, std::uint8_t first_byte = 0) {
  Frame frame;
  frame.id = id;
  frame.size = 2;
  frame.data[0] = first_byte;
  frame.data[1] = 0x5A;
  return frame;
}

std::shared_ptr<VirtualBus> make_bus(VirtualBus::Options options = VirtualBus::Options{}) {
  return std::make_shared<VirtualBus>("test", options);
}

TEST(VirtualBus, DeliversToEveryOtherEndpoint) {
  auto bus = make_bus();
  auto a = bus->open_endpoint("a");
  auto b = bus->open_endpoint("b");
  auto c = bus->open_endpoint("c");
  EXPECT_EQ(bus->endpoint_count(), 3);
  ASSERT_EQ(a->send(frame_with_id(0x123, 7)), TransportStatus::Ok);
  for (Transport* receiver : {b.get(), c.get()}) {
    Frame got;
    ASSERT_EQ(receiver->receive(got, kGenerousWait_s), TransportStatus::Ok);
    EXPECT_EQ(got.id, 0x123u);
    EXPECT_EQ(got.size, 2);
    EXPECT_EQ(got.data[0], 7);
    EXPECT_GT(got.timestamp, 0.0);
    EXPECT_EQ(receiver->counters().frames_received, 1);
  }
  Frame none;
  EXPECT_EQ(a->receive(none, 0.0), TransportStatus::Timeout);  // no loopback by default
  EXPECT_EQ(b->receive(none, 0.01), TransportStatus::Timeout);
  EXPECT_EQ(a->counters().frames_sent, 1);
  EXPECT_EQ(a->name(), "virtual:test");
  b.reset();
  EXPECT_EQ(bus->endpoint_count(), 2);
}

TEST(VirtualBus, LoopbackDeliversToTheSenderToo) {
  VirtualBus::Options options;
  options.loopback = true;
  auto bus = make_bus(options);
  auto a = bus->open_endpoint();
  Frame got;
  ASSERT_EQ(a->send(frame_with_id(0x42)), TransportStatus::Ok);
  ASSERT_EQ(a->receive(got, kGenerousWait_s), TransportStatus::Ok);
  EXPECT_EQ(got.id, 0x42u);
  bus->set_loopback(false);
  ASSERT_EQ(a->send(frame_with_id(0x43)), TransportStatus::Ok);
  EXPECT_EQ(a->receive(got, 0.0), TransportStatus::Timeout);
}

TEST(VirtualBus, TimestampsFromTheBusClockOrTheSender) {
  auto bus = make_bus();
  auto a = bus->open_endpoint(), b = bus->open_endpoint();
  Frame sent = frame_with_id(1);
  sent.timestamp = 12.5;
  Frame first, second;
  const double before = monotonic_time_s();
  ASSERT_EQ(a->send(sent), TransportStatus::Ok);
  ASSERT_EQ(a->send(sent), TransportStatus::Ok);
  ASSERT_EQ(b->receive(first, kGenerousWait_s), TransportStatus::Ok);
  ASSERT_EQ(b->receive(second, kGenerousWait_s), TransportStatus::Ok);
  EXPECT_GE(first.timestamp, before);
  EXPECT_GE(second.timestamp, first.timestamp);
  EXPECT_LE(second.timestamp, monotonic_time_s());

  VirtualBus::Options keep;
  keep.timestamps = VirtualBus::Timestamps::SenderTime;
  auto sim_bus = make_bus(keep);
  auto c = sim_bus->open_endpoint(), d = sim_bus->open_endpoint();
  ASSERT_EQ(c->send(sent), TransportStatus::Ok);
  ASSERT_EQ(d->receive(first, kGenerousWait_s), TransportStatus::Ok);
  EXPECT_EQ(first.timestamp, 12.5);
}

TEST(VirtualBus, FullReceiveRingDropsAndCountsOverruns) {
  VirtualBus::Options options;
  options.queue_capacity = 4;
  auto bus = make_bus(options);
  auto a = bus->open_endpoint(), b = bus->open_endpoint();
  for (std::uint32_t id = 1; id <= 6; ++id)
    ASSERT_EQ(a->send(frame_with_id(id)), TransportStatus::Ok);
  Frame got;
  for (std::uint32_t id = 1; id <= 4; ++id) {
    ASSERT_EQ(b->receive(got, kGenerousWait_s), TransportStatus::Ok);
    EXPECT_EQ(got.id, id);  // the oldest frames are kept, in order
  }
  EXPECT_EQ(b->receive(got, 0.0), TransportStatus::Timeout);
  EXPECT_EQ(b->counters().rx_overruns, 2);
  // The ring is reusable after wrapping.
  for (std::uint32_t id = 10; id < 13; ++id)
    ASSERT_EQ(a->send(frame_with_id(id)), TransportStatus::Ok);
  for (std::uint32_t id = 10; id < 13; ++id) {
    ASSERT_EQ(b->receive(got, kGenerousWait_s), TransportStatus::Ok);
    EXPECT_EQ(got.id, id);
  }
}

TEST(VirtualBus, FramesCrossThreadsInOrder) {
  auto bus = make_bus();
  auto producer_end = bus->open_endpoint(), consumer_end = bus->open_endpoint();
  constexpr int kFrames = 2000;  // fewer than the ring capacity is not required: consumer runs
  std::atomic<int> refused{0};
  std::thread producer([&] {
    for (int i = 0; i < kFrames; ++i) {
      Frame frame = frame_with_id(static_cast<std::uint32_t>(i % 0x800));
      put_int32_be(frame.data.data(), i);
      frame.size = 4;
      if (producer_end->send(frame) != TransportStatus::Ok) ++refused;
    }
  });
  int received = 0;
  Frame got;
  while (received < kFrames && consumer_end->receive(got, kGenerousWait_s) == TransportStatus::Ok) {
    EXPECT_EQ(get_int32_be(got.data.data()), received);
    ++received;
  }
  producer.join();
  EXPECT_EQ(refused, 0);
  EXPECT_EQ(received, kFrames);
  EXPECT_EQ(consumer_end->counters().rx_overruns, 0);
}

TEST(VirtualBus, BusOffStopsSendAndWakesAWaitingReceive) {
  auto bus = make_bus();
  auto a = bus->open_endpoint(), b = bus->open_endpoint();
  TransportStatus waited = TransportStatus::Ok;
  std::atomic<bool> started{false};
  std::thread waiter([&] {
    Frame got;
    started = true;
    waited = b->receive(got, 30.0);  // returns when the bus goes off, long before 30 s
  });
  while (!started) std::this_thread::yield();
  bus->set_bus_off(true);
  waiter.join();
  EXPECT_EQ(waited, TransportStatus::BusOff);
  EXPECT_TRUE(bus->bus_off());
  EXPECT_EQ(a->send(frame_with_id(1)), TransportStatus::BusOff);
  EXPECT_NE(a->last_error().find("bus-off"), std::string::npos);
  Frame got;
  EXPECT_EQ(b->receive(got, 0.0), TransportStatus::BusOff);
  bus->set_bus_off(false);
  EXPECT_EQ(a->send(frame_with_id(2)), TransportStatus::Ok);
  ASSERT_EQ(b->receive(got, kGenerousWait_s), TransportStatus::Ok);
  EXPECT_EQ(got.id, 2u);
}

std::vector<std::uint32_t> ids_surviving(double probability, std::uint64_t seed, long* dropped) {
  auto bus = make_bus();
  bus->set_drop_probability(probability, seed);
  auto a = bus->open_endpoint(), b = bus->open_endpoint();
  for (std::uint32_t id = 0; id < 1000; ++id)
    EXPECT_EQ(a->send(frame_with_id(id)), TransportStatus::Ok);
  std::vector<std::uint32_t> ids;
  Frame got;
  while (b->receive(got, 0.0) == TransportStatus::Ok) ids.push_back(got.id);
  EXPECT_EQ(bus->frames_sent(), 1000);
  *dropped = bus->frames_dropped();
  return ids;
}

TEST(VirtualBus, DropProbabilityIsSeededAndReproducible) {
  long dropped = 0, dropped_again = 0;
  const auto ids = ids_surviving(0.3, 42, &dropped);
  EXPECT_EQ(static_cast<long>(ids.size()), 1000 - dropped);
  EXPECT_GT(dropped, 200);  // binomial(1000, 0.3): 300 ± 14.5
  EXPECT_LT(dropped, 400);
  EXPECT_EQ(ids_surviving(0.3, 42, &dropped_again), ids);
  EXPECT_EQ(dropped_again, dropped);
  EXPECT_NE(ids_surviving(0.3, 43, &dropped_again), ids);
  EXPECT_EQ(ids_surviving(0.0, 1, &dropped).size(), 1000u);
  EXPECT_TRUE(ids_surviving(1.0, 1, &dropped).empty());
  auto bus = make_bus();
  EXPECT_NE(error_message_of([&] { bus->set_drop_probability(1.5); }).find("[0, 1]"),
            std::string::npos);
}

TEST(VirtualBus, RejectsMalformedFramesWithAClearError) {
  auto bus = make_bus();
  auto a = bus->open_endpoint(), b = bus->open_endpoint();
  Frame bad = frame_with_id(0x800);
  EXPECT_EQ(a->send(bad), TransportStatus::Error);
  EXPECT_NE(a->last_error().find("virtual:test"), std::string::npos) << a->last_error();
  EXPECT_NE(a->last_error().find("beyond 11 bits"), std::string::npos) << a->last_error();
  Frame got;
  EXPECT_EQ(b->receive(got, 0.0), TransportStatus::Timeout);
}

TEST(VirtualBus, AccumulatesBusTime) {
  auto bus = make_bus();
  auto a = bus->open_endpoint();
  Frame eight = frame_with_id(0x100);
  eight.size = 8;
  for (int i = 0; i < 10; ++i) ASSERT_EQ(a->send(eight), TransportStatus::Ok);
  EXPECT_NEAR(bus->bus_time_s(), 10 * 135e-6, 1e-12);  // 135 bits worst case at 1 Mbit/s
}

TEST(VirtualBus, ConstructorRejectsBadOptions) {
  VirtualBus::Options options;
  options.queue_capacity = 0;
  EXPECT_NE(error_message_of([&] { VirtualBus("x", options); }).find("queue_capacity"),
            std::string::npos);
}

TEST(OpenTransport, NamedBusesAreSharedWithinTheProcess) {
  EXPECT_EQ(VirtualBus::named("shared-test"), VirtualBus::named("shared-test"));
  EXPECT_NE(VirtualBus::named("shared-test"), VirtualBus::named("other-test"));
  auto from_uri = open_transport("virtual:shared-test");
  auto direct = VirtualBus::named("shared-test")->open_endpoint();
  EXPECT_EQ(from_uri->name(), "virtual:shared-test");
  ASSERT_EQ(from_uri->send(frame_with_id(0x77)), TransportStatus::Ok);
  Frame got;
  ASSERT_EQ(direct->receive(got, kGenerousWait_s), TransportStatus::Ok);
  EXPECT_EQ(got.id, 0x77u);

  auto sim = open_transport("sim");
  auto sim_peer = VirtualBus::named("sim")->open_endpoint();
  EXPECT_EQ(sim->name(), "virtual:sim");
  ASSERT_EQ(sim_peer->send(frame_with_id(0x78)), TransportStatus::Ok);
  ASSERT_EQ(sim->receive(got, kGenerousWait_s), TransportStatus::Ok);
  EXPECT_EQ(got.id, 0x78u);
}

TEST(OpenTransport, MalformedUrisSayWhatIsExpected) {
  const auto message = [](const std::string& uri) {
    return error_message_of([&] { open_transport(uri); });
  };
  EXPECT_NE(message("bogus").find("expected sim, virtual:NAME, socketcan:IFACE"),
            std::string::npos);
  EXPECT_NE(message("virtual:").find("nothing after 'virtual:'"), std::string::npos);
  EXPECT_NE(message("usb:thing").find("unknown transport 'usb'"), std::string::npos);
  EXPECT_NE(message("slcan:/dev/ttyACM0@fast").find("bit rate 'fast'"), std::string::npos);
  EXPECT_NE(message("slcan:/dev/ttyACM0@333333").find("no code for bit rate 333333"),
            std::string::npos);
  EXPECT_NE(message("slcan:@500000").find("no device"), std::string::npos);
  EXPECT_NE(message("slcan:/nonexistent/tty@500000").find("cannot open /nonexistent/tty"),
            std::string::npos);
  EXPECT_NE(message("slcan:/dev/null").find("not a serial device"), std::string::npos);
}

TEST(TransportStatusName, NamesEveryStatus) {
  EXPECT_STREQ(transport_status_name(TransportStatus::Ok), "ok");
  EXPECT_STREQ(transport_status_name(TransportStatus::Timeout), "timeout");
  EXPECT_STREQ(transport_status_name(TransportStatus::WouldBlock), "would-block");
  EXPECT_STREQ(transport_status_name(TransportStatus::BusOff), "bus-off");
  EXPECT_STREQ(transport_status_name(TransportStatus::Closed), "closed");
  EXPECT_STREQ(transport_status_name(TransportStatus::Error), "error");
}

}  // namespace
}  // namespace trajcal::can
