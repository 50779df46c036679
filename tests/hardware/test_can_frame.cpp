// hardware/can_frame: validation, FD lengths, cansend / candump text, bus time, big-endian.
#include "hardware/can_frame.hpp"

#include <gtest/gtest.h>

#include <random>
#include <string>

#include "problems/error.hpp"
#include "tests/support/temp_dir.hpp"

namespace trajcal::can {
namespace {

using trajcal::test::error_message_of;

Frame data_frame(std::uint32_t id, std::initializer_list<int> bytes, bool extended = false) {
  Frame frame;
  frame.id = id;
  frame.extended = extended;
  for (int byte : bytes) frame.data[frame.size++] = static_cast<std::uint8_t>(byte);
  return frame;
}

TEST(CanFrameValidate, AcceptsWellFormedFrames) {
  EXPECT_NO_THROW(validate(data_frame(0x7FF, {1, 2, 3, 4, 5, 6, 7, 8})));
  EXPECT_NO_THROW(validate(data_frame(0x1FFFFFFF, {}, true)));
  Frame fd = data_frame(0x123, {});
  fd.fd = true;
  fd.bitrate_switch = true;
  fd.size = 64;
  EXPECT_NO_THROW(validate(fd));
  Frame remote;
  remote.id = 0x10;
  remote.remote = true;
  remote.size = 8;
  EXPECT_NO_THROW(validate(remote));
}

TEST(CanFrameValidate, NamesWhatIsWrong) {
  EXPECT_NE(error_message_of([] { validate(data_frame(0x800, {})); }).find("beyond 11 bits"),
            std::string::npos);
  EXPECT_NE(
      error_message_of([] { validate(data_frame(0x20000000, {}, true)); }).find("beyond 29 bits"),
      std::string::npos);
  Frame long_classic = data_frame(0x1, {});
  long_classic.size = 9;
  EXPECT_NE(error_message_of([&] { validate(long_classic); }).find("size 9 > 8"),
            std::string::npos);
  Frame bad_fd = long_classic;
  bad_fd.fd = true;
  const std::string fd_message = error_message_of([&] { validate(bad_fd); });
  EXPECT_NE(fd_message.find("not a CAN FD length"), std::string::npos) << fd_message;
  EXPECT_NE(fd_message.find("0x1"), std::string::npos) << fd_message;
  Frame remote_fd;
  remote_fd.remote = remote_fd.fd = true;
  EXPECT_NE(error_message_of([&] { validate(remote_fd); }).find("remote frame cannot be CAN FD"),
            std::string::npos);
  Frame remote_data = data_frame(0x5, {0xAA});
  remote_data.remote = true;
  EXPECT_NE(error_message_of([&] { validate(remote_data); }).find("carries data"),
            std::string::npos);
  Frame brs_classic = data_frame(0x5, {});
  brs_classic.bitrate_switch = true;
  EXPECT_NE(error_message_of([&] { validate(brs_classic); }).find("bitrate_switch"),
            std::string::npos);
}

TEST(CanFrameFdSizes, ValidLengthsAndRounding) {
  for (int size = 0; size <= 8; ++size) EXPECT_TRUE(is_valid_fd_size(size)) << size;
  for (int size : {12, 16, 20, 24, 32, 48, 64}) EXPECT_TRUE(is_valid_fd_size(size)) << size;
  for (int size : {-1, 9, 10, 11, 13, 33, 63, 65}) EXPECT_FALSE(is_valid_fd_size(size)) << size;
  EXPECT_EQ(fd_size_at_least(0), 0);
  EXPECT_EQ(fd_size_at_least(8), 8);
  EXPECT_EQ(fd_size_at_least(9), 12);
  EXPECT_EQ(fd_size_at_least(17), 20);
  EXPECT_EQ(fd_size_at_least(33), 48);
  EXPECT_EQ(fd_size_at_least(64), 64);
  EXPECT_THROW(fd_size_at_least(65), Error);
}

TEST(CandumpText, WritesCanUtilsNotation) {
  EXPECT_EQ(to_candump_text(data_frame(0x123, {0xDE, 0xAD, 0xBE, 0xEF})), "123#DEADBEEF");
  EXPECT_EQ(to_candump_text(data_frame(0x5, {})), "005#");
  EXPECT_EQ(to_candump_text(data_frame(0x12345678, {0x01}, true)), "12345678#01");
  EXPECT_EQ(to_candump_text(data_frame(0x1, {}, true)), "00000001#");
  Frame remote;
  remote.id = 0x123;
  remote.remote = true;
  EXPECT_EQ(to_candump_text(remote), "123#R");
  remote.size = 3;
  EXPECT_EQ(to_candump_text(remote), "123#R3");
  Frame fd = data_frame(0x123, {0xDE, 0xAD, 0xBE, 0xEF});
  fd.fd = true;
  fd.bitrate_switch = true;
  EXPECT_EQ(to_candump_text(fd), "123##1DEADBEEF");
  fd.bitrate_switch = false;
  EXPECT_EQ(to_candump_text(fd), "123##0DEADBEEF");
  Frame error = data_frame(0x004, {0, 0x04, 0, 0, 0, 0, 0, 0});
  error.error = true;
  EXPECT_EQ(to_candump_text(error), "20000004#0004000000000000");
}

TEST(CandumpText, ParseInvertsWrite) {
  Frame fd;
  fd.id = 0x1ABCDEF;
  fd.extended = fd.fd = fd.bitrate_switch = true;
  fd.size = 64;
  for (int i = 0; i < 64; ++i) fd.data[i] = static_cast<std::uint8_t>(i * 7);
  Frame remote;
  remote.id = 0x1FFFFFFF;
  remote.extended = remote.remote = true;
  remote.size = 8;
  Frame error = data_frame(0x40, {0, 0, 0, 0, 0, 0, 0, 0});
  error.error = true;
  for (const Frame& frame :
       {data_frame(0x7FF, {0, 0xFF, 0x10}), data_frame(0, {}),
        data_frame(0x18FF50E5, {1, 2, 3, 4, 5, 6, 7, 8}, true), fd, remote, error}) {
    const std::string text = to_candump_text(frame);
    const Frame parsed = parse_candump_text(text);
    EXPECT_EQ(parsed.id, frame.id) << text;
    EXPECT_EQ(parsed.extended, frame.extended) << text;
    EXPECT_EQ(parsed.remote, frame.remote) << text;
    EXPECT_EQ(parsed.fd, frame.fd) << text;
    EXPECT_EQ(parsed.bitrate_switch, frame.bitrate_switch) << text;
    EXPECT_EQ(parsed.error, frame.error) << text;
    EXPECT_EQ(parsed.size, frame.size) << text;
    EXPECT_EQ(parsed.data, frame.data) << text;
    EXPECT_EQ(to_candump_text(parsed), text);
  }
}

TEST(CandumpText, ParsesCansendVariants) {
  const Frame dotted = parse_candump_text("1F334455#11.22.33.44");
  EXPECT_TRUE(dotted.extended);
  EXPECT_EQ(dotted.id, 0x1F334455u);
  EXPECT_EQ(dotted.size, 4);
  EXPECT_EQ(dotted.data[3], 0x44);
  const Frame lower = parse_candump_text("5a1#deadbeef");
  EXPECT_EQ(lower.id, 0x5A1u);
  EXPECT_EQ(lower.data[0], 0xDE);
  const Frame remote = parse_candump_text("123#r");
  EXPECT_TRUE(remote.remote);
  EXPECT_EQ(remote.size, 0);
  const Frame raw_dlc = parse_candump_text("123#1122334455667788_E");
  EXPECT_EQ(raw_dlc.size, 8);
  const Frame esi = parse_candump_text("123##3AA");  // BRS | ESI flags
  EXPECT_TRUE(esi.fd && esi.bitrate_switch);
  EXPECT_EQ(esi.size, 1);
}

TEST(CandumpText, MalformedTextSaysWhereAndWhat) {
  const auto message = [](const std::string& text) {
    return error_message_of([&] { parse_candump_text(text); });
  };
  EXPECT_NE(message("123").find("no '#'"), std::string::npos);
  EXPECT_NE(message("12#00").find("3 (standard) or 8 (extended)"), std::string::npos);
  EXPECT_NE(message("12G#00").find("character 3"), std::string::npos);
  EXPECT_NE(message("800#00").find("beyond 0x7FF"), std::string::npos);
  EXPECT_NE(message("123#ABC").find("pairs of hex digits"), std::string::npos);
  EXPECT_NE(message("123#001122334455667788").find("more than 8 data bytes"), std::string::npos);
  EXPECT_NE(message("123##1001122334455667788").find("not a CAN FD length"), std::string::npos);
  EXPECT_NE(message("123##").find("FD flags"), std::string::npos);
  EXPECT_NE(message("123#R9").find("0..8"), std::string::npos);
  EXPECT_NE(message("40000000#").find("29 bits"), std::string::npos);
  EXPECT_NE(message("123#00").find("<no exception>"), std::string::npos);
  EXPECT_NE(message("12G#00").find("'12G#00'"), std::string::npos);
}

TEST(CandumpText, RandomTextNeverCrashes) {
  std::mt19937 random(11);
  const std::string alphabet = "0123456789abcdefABCDEF#.Rr_ xZ";
  int parsed = 0;
  for (int i = 0; i < 20000; ++i) {
    std::string text(random() % 24, ' ');
    for (char& c : text) c = alphabet[random() % alphabet.size()];
    try {
      const Frame frame = parse_candump_text(text);
      EXPECT_NO_THROW(validate(frame)) << text;  // whatever parses is a well-formed frame
      ++parsed;
    } catch (const Error&) {
    }
  }
  EXPECT_GT(parsed, 0);
}

TEST(FrameBits, ClassicMatchesTheCanSchedulabilityFormula) {
  // Davis, Burns, Bril, Lukkien (2007): C = (g + 8s + 13 + floor((g + 8s - 1) / 4)) bits,
  // g = 34 (11-bit id) or 54 (29-bit id).
  const Frame standard8 = data_frame(0x123, {1, 2, 3, 4, 5, 6, 7, 8});
  EXPECT_EQ(frame_bits(standard8, false), 111);
  EXPECT_EQ(frame_bits(standard8, true), 135);
  const Frame standard0 = data_frame(0x123, {});
  EXPECT_EQ(frame_bits(standard0, false), 47);
  EXPECT_EQ(frame_bits(standard0, true), 55);
  const Frame extended8 = data_frame(0x123, {1, 2, 3, 4, 5, 6, 7, 8}, true);
  EXPECT_EQ(frame_bits(extended8, false), 131);
  EXPECT_EQ(frame_bits(extended8, true), 160);
  Frame remote = data_frame(0x123, {});
  remote.remote = true;
  remote.size = 8;  // requested length: no data field on the bus
  EXPECT_EQ(frame_bits(remote, true), 55);
  EXPECT_DOUBLE_EQ(frame_time_s(standard8, 1000000), 135e-6);
  EXPECT_DOUBLE_EQ(frame_time_s(extended8, 500000), 320e-6);
  EXPECT_THROW(frame_time_s(standard8, 0), Error);
}

TEST(FrameBits, FdDataPhaseRunsAtTheDataBitRate) {
  Frame fd;
  fd.id = 0x123;
  fd.fd = true;
  fd.size = 64;
  const double plain_bits = frame_bits(fd, true);
  fd.bitrate_switch = true;
  const FrameBitCount split = frame_bit_count(fd, true);
  EXPECT_DOUBLE_EQ(split.nominal + split.data, plain_bits);  // BRS only moves bits
  EXPECT_GT(split.data, 8 * 64);
  EXPECT_LT(split.nominal, 50);
  // 64 bytes at 1 / 5 Mbit/s: far below the 64 · 8 bits at the nominal rate alone.
  const double switched = frame_time_s(fd, 1000000, 5000000);
  EXPECT_DOUBLE_EQ(switched, split.nominal / 1e6 + split.data / 5e6);
  EXPECT_LT(switched, 64 * 8 / 1e6);
  // Without BRS the data bit rate is irrelevant.
  fd.bitrate_switch = false;
  EXPECT_DOUBLE_EQ(frame_time_s(fd, 1000000, 5000000), plain_bits / 1e6);
  // CRC-21 above 16 bytes: one more byte costs more than 8 bits at the 16 -> 20 step.
  Frame fd16 = fd, fd20 = fd;
  fd16.size = 16;
  fd20.size = 20;
  EXPECT_GT(frame_bits(fd20, false) - frame_bits(fd16, false), 32);
}

TEST(BigEndian, Int32RoundTripAndLayout) {
  std::uint8_t bytes[4];
  put_int32_be(bytes, 0x01020304);
  EXPECT_EQ(bytes[0], 0x01);
  EXPECT_EQ(bytes[3], 0x04);
  put_int32_be(bytes, -2);
  EXPECT_EQ(bytes[0], 0xFF);
  EXPECT_EQ(bytes[3], 0xFE);
  for (std::int32_t value : {0, 1, -1, 16777216, -16777216, INT32_MAX, INT32_MIN}) {
    put_int32_be(bytes, value);
    EXPECT_EQ(get_int32_be(bytes), value);
  }
}

}  // namespace
}  // namespace trajcal::can
