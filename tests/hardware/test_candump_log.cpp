// hardware/candump_log: `candump -L` lines, writer -> reader round trips, can-utils samples,
// FILE:LINE errors, and replay onto a virtual bus (checked by order and timestamps only).
#include "hardware/candump_log.hpp"

#include <gtest/gtest.h>

#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "hardware/virtual_bus.hpp"
#include "problems/error.hpp"
#include "tests/support/temp_dir.hpp"

namespace trajcal::can {
namespace {

using trajcal::test::error_message_of;
using trajcal::test::has_file_line;
using trajcal::test::TempDir;

std::string read_text(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream text;
  text << in.rdbuf();
  return text.str();
}

std::vector<Frame> sample_frames() {
  std::vector<Frame> frames;
  Frame standard;
  standard.id = 0x123;
  standard.size = 4;
  standard.data = {0xDE, 0xAD, 0xBE, 0xEF};
  frames.push_back(standard);
  Frame extended;
  extended.id = 0x18FF50E5;
  extended.extended = true;
  extended.size = 8;
  extended.data = {1, 2, 3, 4, 5, 6, 7, 8};
  frames.push_back(extended);
  Frame empty;
  empty.id = 0x7FF;
  frames.push_back(empty);
  Frame remote;
  remote.id = 0x321;
  remote.remote = true;
  remote.size = 2;
  frames.push_back(remote);
  Frame remote_extended;
  remote_extended.id = 0x1ABCDE;
  remote_extended.extended = remote_extended.remote = true;
  frames.push_back(remote_extended);
  Frame fd;
  fd.id = 0x0E2;
  fd.fd = fd.bitrate_switch = true;
  fd.size = 64;
  for (int i = 0; i < 64; ++i) fd.data[i] = static_cast<std::uint8_t>(255 - i);
  frames.push_back(fd);
  Frame fd_extended;
  fd_extended.id = 0x12345678 & 0x1FFFFFFF;
  fd_extended.extended = fd_extended.fd = true;
  fd_extended.size = 12;
  fd_extended.data[11] = 0x5A;
  frames.push_back(fd_extended);
  Frame error;
  error.error = true;
  error.id = 0x040 | 0x004;  // CAN_ERR_BUSOFF | CAN_ERR_CRTL
  error.size = 8;
  error.data[1] = 0x10;
  frames.push_back(error);
  return frames;
}

void expect_same_frame(const Frame& got, const Frame& want, const std::string& where) {
  EXPECT_EQ(got.id, want.id) << where;
  EXPECT_EQ(got.extended, want.extended) << where;
  EXPECT_EQ(got.remote, want.remote) << where;
  EXPECT_EQ(got.fd, want.fd) << where;
  EXPECT_EQ(got.bitrate_switch, want.bitrate_switch) << where;
  EXPECT_EQ(got.error, want.error) << where;
  EXPECT_EQ(got.size, want.size) << where;
  EXPECT_EQ(got.data, want.data) << where;
}

TEST(CandumpLine, FormatsLikeCandump) {
  Frame frame;
  frame.id = 0x123;
  frame.size = 4;
  frame.data = {0xDE, 0xAD, 0xBE, 0xEF};
  EXPECT_EQ(format_candump_line(1436509052249713, "can0", frame),
            "(1436509052.249713) can0 123#DEADBEEF");
  EXPECT_EQ(format_candump_line(5, "vcan1", frame), "(0000000000.000005) vcan1 123#DEADBEEF");
  EXPECT_NE(error_message_of([&] { format_candump_line(0, "can 0", frame); }).find("white space"),
            std::string::npos);
}

TEST(CandumpLog, WriteThenReadIsBitExact) {
  TempDir dir("candump");
  const std::string path = (dir.path() / "round.log").string();
  const auto frames = sample_frames();
  {
    CandumpWriter writer(path, "can0");
    std::int64_t time_us = 1436509052249713;
    for (const Frame& frame : frames) {
      writer.write(frame, time_us);
      time_us += 1001;
    }
    Frame stamped = frames[0];
    stamped.timestamp = 1436509099.000001;  // the double timestamp path rounds to the µs
    writer.write(stamped);
    writer.flush();
    EXPECT_EQ(writer.lines_written(), static_cast<long>(frames.size()) + 1);
  }
  const auto records = read_candump_log(path);
  ASSERT_EQ(records.size(), frames.size() + 1);
  std::int64_t time_us = 1436509052249713;
  for (size_t i = 0; i < frames.size(); ++i) {
    EXPECT_EQ(records[i].time_us, time_us);
    EXPECT_EQ(records[i].interface, "can0");
    EXPECT_EQ(records[i].line, static_cast<int>(i) + 1);
    EXPECT_DOUBLE_EQ(records[i].frame.timestamp, time_us * 1e-6);
    expect_same_frame(records[i].frame, frames[i], "line " + std::to_string(i + 1));
    time_us += 1001;
  }
  EXPECT_EQ(records.back().time_us, 1436509099000001);

  // Writing what was read reproduces the file byte for byte.
  const std::string copy = (dir.path() / "copy.log").string();
  {
    CandumpWriter writer(copy, "can0");
    for (const auto& record : records) writer.write(record.frame, record.time_us);
  }
  EXPECT_EQ(read_text(copy), read_text(path));
  const std::string text = read_text(path);
  EXPECT_NE(text.find("(1436509052.249713) can0 123#DEADBEEF\n"), std::string::npos);
  EXPECT_NE(text.find(" can0 321#R2\n"), std::string::npos);
  EXPECT_NE(text.find(" can0 001ABCDE#R\n"), std::string::npos);
  EXPECT_NE(text.find(" can0 0E2##1FFFEFD"), std::string::npos);
  EXPECT_NE(text.find(" can0 12345678##0"), std::string::npos);
  EXPECT_NE(text.find(" can0 20000044#0010000000000000\n"), std::string::npos);
}

TEST(CandumpLog, ReadsCanUtilsSamples) {
  TempDir dir("candump");
  // Lines as candump -L and canplayer's documentation show them, plus FD, error, a direction
  // suffix of newer can-utils, a padded interface column, a comment and a blank line.
  const std::string path = dir.write("sample.log",
                                     "(1436509052.249713) vcan0 044#2A366C2BBA\n"
                                     "(1436509052.449847) vcan0 0F6#7ADFE07BD2\n"
                                     "(1436509052.650004) vcan0 236#C3406B09F4C88036\n"
                                     "(1436509053.050284) vcan0 7A1#\n"
                                     "(1436509053.250409) vcan0 4CA#R\n"
                                     "# a comment\n"
                                     "\n"
                                     "(1543915201.541853)  can1 0E2##1112233445566778899AABBCC\n"
                                     "(1570000000.000000) can0 20000080#0000000000000000\n"
                                     "(1570000000.100000) can0 1F334455#1122 R\r\n");
  const auto records = read_candump_log(path);
  ASSERT_EQ(records.size(), 8u);
  EXPECT_EQ(records[0].time_us, 1436509052249713);
  EXPECT_EQ(records[0].interface, "vcan0");
  EXPECT_EQ(records[0].frame.id, 0x044u);
  EXPECT_EQ(records[0].frame.size, 5);
  EXPECT_EQ(records[0].frame.data[4], 0xBA);
  EXPECT_EQ(records[3].frame.size, 0);
  EXPECT_TRUE(records[4].frame.remote);
  EXPECT_EQ(records[5].line, 8);
  EXPECT_EQ(records[5].interface, "can1");
  EXPECT_TRUE(records[5].frame.fd);
  EXPECT_TRUE(records[5].frame.bitrate_switch);
  EXPECT_EQ(records[5].frame.size, 12);
  EXPECT_TRUE(records[6].frame.error);
  EXPECT_EQ(records[6].frame.id, 0x80u);  // CAN_ERR_BUSERROR
  EXPECT_TRUE(records[7].frame.extended);
  EXPECT_EQ(records[7].frame.id, 0x1F334455u);
}

TEST(CandumpLog, MalformedLinesGiveFileLineErrors) {
  TempDir dir("candump");
  const struct {
    const char* line;
    const char* says;
  } cases[] = {
      {"1436509052.249713 can0 123#00", "expected '('"},
      {"(1436509052) can0 123#00", "(seconds.microseconds)"},
      {"(1436509052.2497131) can0 123#00", "more than 6 fractional digits"},
      {"(1436509052.249713 can0 123#00", "expected ')'"},
      {"(1436509052.249713)", "interface name"},
      {"(1436509052.249713) can0", "expected a frame"},
      {"(1436509052.249713) can0 123#0", "pairs of hex digits"},
      {"(1436509052.249713) can0 1234#00", "3 (standard) or 8 (extended)"},
      {"(1436509052.249713) can0 123#00 extra", "unexpected text 'extra'"},
  };
  for (const auto& bad : cases) {
    const std::string path =
        dir.write("bad.log", std::string("(1.000000) can0 001#01\n") + bad.line + "\n");
    const std::string message = error_message_of([&] { read_candump_log(path); });
    EXPECT_TRUE(has_file_line(message, path)) << message;
    EXPECT_NE(message.find(path + ":2: "), std::string::npos) << message;
    EXPECT_NE(message.find(bad.says), std::string::npos) << bad.line << " -> " << message;
  }
  EXPECT_NE(error_message_of([&] {
              read_candump_log((dir.path() / "missing.log").string());
            }).find("cannot open the CAN log"),
            std::string::npos);
  EXPECT_NE(error_message_of([&] {
              CandumpWriter writer((dir.path() / "no/dir.log").string());
            }).find("cannot create the CAN log"),
            std::string::npos);
}

TEST(CandumpLog, SkipModeCountsMalformedLines) {
  TempDir dir("candump");
  const std::string path = dir.write("mixed.log",
                                     "(1.000000) can0 001#01\n"
                                     "garbage\n"
                                     "(2.000000) can0 002#0\n"
                                     "(3.000000) can0 003#03\n");
  long malformed = 0;
  const auto records = read_candump_log(path, MalformedLines::Skip, &malformed);
  ASSERT_EQ(records.size(), 2u);
  EXPECT_EQ(records[0].frame.id, 1u);
  EXPECT_EQ(records[1].frame.id, 3u);
  EXPECT_EQ(records[1].line, 4);
  EXPECT_EQ(malformed, 2);
  CandumpReader reader(path, MalformedLines::Skip);
  CandumpRecord record;
  while (reader.next(record)) {
  }
  EXPECT_NE(reader.last_malformed().find(path + ":3: "), std::string::npos)
      << reader.last_malformed();
}

// Replay with an injected clock: the deadlines the replayer waits for are recorded instead of
// slept, so timing is checked exactly and never by wall clock.
TEST(CandumpReplay, HonoursScaledGapsAndOrderOnAVirtualBus) {
  TempDir dir("candump");
  const std::string path = dir.write("replay.log",
                                     "(100.000000) can0 010#00\n"
                                     "(100.000000) can0 011#01\n"
                                     "(100.250000) can1 099#FF\n"
                                     "(100.500000) can0 012#02\n"
                                     "(102.000000) can0 20000004#0000000000000000\n"
                                     "(103.000000) can0 013#0304\n");
  VirtualBus::Options options;
  options.timestamps = VirtualBus::Timestamps::SenderTime;
  auto bus = std::make_shared<VirtualBus>("replay", options);
  auto player = bus->open_endpoint("player");
  auto listener = bus->open_endpoint("listener");

  std::vector<double> waits;
  ReplayOptions replay;
  replay.speed = 2.0;
  replay.interface = "can0";
  replay.wait_until = [&](double offset_s) { waits.push_back(offset_s); };
  const ReplayResult result = replay_candump_file(path, *player, replay);
  EXPECT_EQ(result.frames_sent, 4);
  EXPECT_EQ(result.frames_skipped, 2);  // the can1 frame and the error frame
  EXPECT_DOUBLE_EQ(result.log_duration_s, 3.0);
  const std::vector<double> expected_waits = {0.0, 0.0, 0.25, 1.5};  // log offsets / speed 2
  ASSERT_EQ(waits.size(), expected_waits.size());
  for (size_t i = 0; i < waits.size(); ++i) EXPECT_NEAR(waits[i], expected_waits[i], 1e-12);

  const std::uint32_t expected_ids[] = {0x10, 0x11, 0x12, 0x13};
  const double expected_times[] = {100.0, 100.0, 100.5, 103.0};
  for (int i = 0; i < 4; ++i) {
    Frame got;
    ASSERT_EQ(listener->receive(got, 2.0), TransportStatus::Ok);
    EXPECT_EQ(got.id, expected_ids[i]);
    EXPECT_DOUBLE_EQ(got.timestamp, expected_times[i]);
  }
  Frame none;
  EXPECT_EQ(listener->receive(none, 0.0), TransportStatus::Timeout);
}

TEST(CandumpReplay, AsFastAsPossibleAndFailures) {
  TempDir dir("candump");
  const std::string path = dir.write("fast.log",
                                     "(5.000000) can0 001#01\n"
                                     "(9.000000) can0 002#02\n"
                                     "(8.000000) can0 003#03\n");
  auto bus = std::make_shared<VirtualBus>("replay-fast");
  auto player = bus->open_endpoint(), listener = bus->open_endpoint();
  ReplayOptions fastest;
  fastest.speed = 0;
  int waits = 0;
  fastest.wait_until = [&](double) { ++waits; };
  const std::string backwards =
      error_message_of([&] { replay_candump_file(path, *player, fastest); });
  EXPECT_NE(backwards.find(path + ":3: timestamp goes backwards"), std::string::npos) << backwards;
  EXPECT_EQ(waits, 0);
  Frame got;
  ASSERT_EQ(listener->receive(got, 2.0), TransportStatus::Ok);
  EXPECT_EQ(got.id, 1u);
  ASSERT_EQ(listener->receive(got, 2.0), TransportStatus::Ok);
  EXPECT_EQ(got.id, 2u);

  bus->set_bus_off(true);
  const std::string bus_off =
      error_message_of([&] { replay_candump_file(path, *player, fastest); });
  EXPECT_NE(bus_off.find(path + ":1: replay onto virtual:replay-fast failed: bus-off"),
            std::string::npos)
      << bus_off;
}

}  // namespace
}  // namespace trajcal::can
