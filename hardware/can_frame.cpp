#include "hardware/can_frame.hpp"

#include <cmath>
#include <cstdio>

#include "problems/error.hpp"

namespace trajcal::can {
namespace {

constexpr std::uint32_t kStandardIdMask = 0x7FF;
constexpr std::uint32_t kExtendedIdMask = 0x1FFFFFFF;
constexpr std::uint32_t kErrorFlag = 0x20000000;  // CAN_ERR_FLAG in candump text
constexpr char kHexDigits[] = "0123456789ABCDEF";

int hex_value(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

[[noreturn]] void throw_parse_error(const std::string& text, size_t position,
                                    const std::string& what) {
  throw Error("CAN frame '" + text + "': character " + std::to_string(position + 1) + ": " + what);
}

std::string frame_label(const Frame& frame) {
  char label[48];
  std::snprintf(label, sizeof label, "CAN frame id 0x%X", static_cast<unsigned>(frame.id));
  return label;
}

}  // namespace

bool is_valid_fd_size(int size) {
  if (size >= 0 && size <= 8) return true;
  return size == 12 || size == 16 || size == 20 || size == 24 || size == 32 || size == 48 ||
         size == 64;
}

int fd_size_at_least(int size) {
  if (size < 0) return 0;
  static constexpr int kSizes[] = {0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64};
  for (int candidate : kSizes)
    if (candidate >= size) return candidate;
  throw Error("CAN FD data length " + std::to_string(size) + " exceeds 64 bytes");
}

void validate(const Frame& frame) {
  // Builds the message only on failure: validate runs on every send.
  const auto fail = [&frame](const std::string& what) {
    throw Error(frame_label(frame) + ": " + what);
  };
  if (frame.error) {
    if (frame.id > kExtendedIdMask) fail("error class beyond 29 bits");
    if (frame.fd || frame.remote) fail("an error frame cannot be FD or remote");
    if (frame.size > 8) fail("error frame size " + std::to_string(frame.size) + " > 8");
    return;
  }
  if (frame.extended ? frame.id > kExtendedIdMask : frame.id > kStandardIdMask)
    fail(std::string("identifier beyond ") + (frame.extended ? "29" : "11") + " bits");
  if (frame.bitrate_switch && !frame.fd) fail("bitrate_switch is set on a classic (non-FD) frame");
  if (frame.remote) {
    if (frame.fd) fail("a remote frame cannot be CAN FD");
    if (frame.size > 8)
      fail("remote frame requests " + std::to_string(frame.size) + " bytes (at most 8)");
    for (int i = 0; i < frame.size; ++i)
      if (frame.data[i] != 0) fail("remote frame carries data");
    return;
  }
  if (frame.fd) {
    if (!is_valid_fd_size(frame.size))
      fail("size " + std::to_string(frame.size) +
           " is not a CAN FD length (0..8, 12, 16, 20, 24, 32, 48, 64)");
  } else if (frame.size > 8) {
    fail("classic frame size " + std::to_string(frame.size) + " > 8");
  }
}

int format_candump_text(const Frame& frame, char (&text)[kCandumpTextCapacity]) {
  int at = 0;
  const auto put_hex = [&](std::uint32_t value, int digits) {
    for (int shift = 4 * (digits - 1); shift >= 0; shift -= 4)
      text[at++] = kHexDigits[(value >> shift) & 0xF];
  };
  if (frame.error) {
    put_hex(kErrorFlag | (frame.id & kExtendedIdMask), 8);
  } else if (frame.extended) {
    put_hex(frame.id & 0xFFFFFFFF, 8);
  } else {
    put_hex(frame.id & 0xFFF, 3);
  }
  text[at++] = '#';
  if (frame.remote && !frame.fd) {
    text[at++] = 'R';
    if (frame.size > 0 && frame.size <= 8) text[at++] = kHexDigits[frame.size];
    return at;
  }
  if (frame.fd) {
    text[at++] = '#';
    text[at++] = kHexDigits[frame.bitrate_switch ? 1 : 0];  // CANFD_BRS
  }
  const int size = frame.size > 64 ? 64 : frame.size;
  for (int i = 0; i < size; ++i) {
    text[at++] = kHexDigits[frame.data[i] >> 4];
    text[at++] = kHexDigits[frame.data[i] & 0xF];
  }
  return at;
}

std::string to_candump_text(const Frame& frame) {
  char text[kCandumpTextCapacity];
  return std::string(text, format_candump_text(frame, text));
}

Frame parse_candump_text(const std::string& text) {
  Frame frame;
  const size_t hash = text.find('#');
  if (hash == std::string::npos) throw_parse_error(text, text.size(), "no '#' after the id");
  if (hash != 3 && hash != 8)
    throw_parse_error(text, 0, "the id must have 3 (standard) or 8 (extended) hex digits");
  std::uint32_t id = 0;
  for (size_t i = 0; i < hash; ++i) {
    const int digit = hex_value(text[i]);
    if (digit < 0) throw_parse_error(text, i, "not a hex digit in the id");
    id = (id << 4) | static_cast<std::uint32_t>(digit);
  }
  if (hash == 3) {
    if (id > kStandardIdMask) throw_parse_error(text, 0, "standard id beyond 0x7FF");
  } else if (id & kErrorFlag) {
    if (id > (kErrorFlag | kExtendedIdMask))
      throw_parse_error(text, 0, "id beyond 29 bits plus the error flag");
    frame.error = true;
    id &= kExtendedIdMask;
  } else {
    if (id > kExtendedIdMask) throw_parse_error(text, 0, "extended id beyond 29 bits");
    frame.extended = true;
  }
  frame.id = id;

  size_t at = hash + 1;
  if (at < text.size() && text[at] == '#') {  // CAN FD: "##<flags><data>"
    if (frame.error) throw_parse_error(text, at, "an error frame cannot be CAN FD");
    frame.fd = true;
    ++at;
    const int flags = at < text.size() ? hex_value(text[at]) : -1;
    if (flags < 0) throw_parse_error(text, at, "expected one hex digit of FD flags after '##'");
    frame.bitrate_switch = (flags & 0x1) != 0;
    ++at;
  } else if (at < text.size() && (text[at] == 'R' || text[at] == 'r')) {
    if (frame.error) throw_parse_error(text, at, "an error frame cannot be remote");
    frame.remote = true;
    ++at;
    if (at < text.size()) {
      const int length = hex_value(text[at]);
      if (length < 0 || length > 8)
        throw_parse_error(text, at, "remote request length must be one digit 0..8");
      frame.size = static_cast<std::uint8_t>(length);
      ++at;
    }
    if (at != text.size()) throw_parse_error(text, at, "unexpected text after the remote frame");
    return frame;
  }

  const int max_size = frame.fd ? 64 : 8;
  int size = 0;
  while (at < text.size()) {
    if (text[at] == '.') {  // cansend accepts '.' between bytes
      ++at;
      continue;
    }
    if (!frame.fd && text[at] == '_' && size == 8) {  // "_<raw DLC 9..F>" of newer can-utils
      if (at + 2 != text.size() || hex_value(text[at + 1]) < 9)
        throw_parse_error(text, at, "expected one raw DLC digit 9..F after '_'");
      break;
    }
    const int high = hex_value(text[at]);
    const int low = at + 1 < text.size() ? hex_value(text[at + 1]) : -1;
    if (high < 0 || low < 0) throw_parse_error(text, at, "data must be pairs of hex digits");
    if (size == max_size)
      throw_parse_error(text, at, "more than " + std::to_string(max_size) + " data bytes");
    frame.data[size++] = static_cast<std::uint8_t>(high << 4 | low);
    at += 2;
  }
  if (frame.fd && !is_valid_fd_size(size))
    throw_parse_error(text, hash, std::to_string(size) + " data bytes is not a CAN FD length");
  frame.size = static_cast<std::uint8_t>(size);
  return frame;
}

FrameBitCount frame_bit_count(const Frame& frame, bool worst_case_stuffing) {
  FrameBitCount bits;
  if (frame.error) {
    bits.nominal = 6 + 6 + 8 + 3;  // flag, superposed flags of the others, delimiter, IFS
    return bits;
  }
  if (!frame.fd) {
    const int data_bits = frame.remote ? 0 : 8 * frame.size;
    // Bits subject to stuffing: SOF .. CRC (34 with an 11-bit id, 54 with a 29-bit id).
    const int stuffed_region = (frame.extended ? 54 : 34) + data_bits;
    bits.nominal = stuffed_region + 13;  // CRC delimiter, ACK slot + delimiter, EOF, IFS
    if (worst_case_stuffing) bits.nominal += std::floor((stuffed_region - 1) / 4.0);
    return bits;
  }
  // CAN FD. Arbitration phase up to and including BRS at the nominal rate.
  const int arbitration =
      frame.extended ? 1 + 11 + 1 + 1 + 18 + 1 + 1 + 1 + 1 : 1 + 11 + 1 + 1 + 1 + 1 + 1;
  const int data_bits = 8 * frame.size;
  const int crc_length = frame.size <= 16 ? 17 : 21;
  // Data phase: ESI, DLC, data, stuff-bit count (4), CRC; fixed stuff bits every 4 bits from
  // the stuff count on.
  const int dynamic_data = 1 + 4 + data_bits;
  const int fixed_stuff = (4 + crc_length + 3) / 4;
  double nominal = arbitration + 1 + 1 + 1 + 7 + 3;  // CRC delimiter, ACK, ACK delim, EOF, IFS
  double data = dynamic_data + 4 + crc_length + fixed_stuff;
  if (worst_case_stuffing) {
    const double total_stuff = std::floor((arbitration + dynamic_data - 1) / 4.0);
    const double arbitration_stuff = std::floor(arbitration / 4.0);
    nominal += arbitration_stuff;
    data += total_stuff - arbitration_stuff;
  }
  if (frame.bitrate_switch) {
    bits.nominal = nominal;
    bits.data = data;
  } else {
    bits.nominal = nominal + data;
  }
  return bits;
}

double frame_bits(const Frame& frame, bool worst_case_stuffing) {
  const FrameBitCount bits = frame_bit_count(frame, worst_case_stuffing);
  return bits.nominal + bits.data;
}

double frame_time_s(const Frame& frame, int bitrate, int data_bitrate) {
  if (bitrate <= 0) throw Error("CAN bit rate must be > 0 bit/s, got " + std::to_string(bitrate));
  if (data_bitrate <= 0) data_bitrate = bitrate;
  const FrameBitCount bits = frame_bit_count(frame, true);
  return bits.nominal / bitrate + bits.data / data_bitrate;
}

void put_int32_be(std::uint8_t* at, std::int32_t value) {
  const auto bits = static_cast<std::uint32_t>(value);
  at[0] = static_cast<std::uint8_t>(bits >> 24);
  at[1] = static_cast<std::uint8_t>(bits >> 16);
  at[2] = static_cast<std::uint8_t>(bits >> 8);
  at[3] = static_cast<std::uint8_t>(bits);
}

std::int32_t get_int32_be(const std::uint8_t* at) {
  const std::uint32_t bits = static_cast<std::uint32_t>(at[0]) << 24 |
                             static_cast<std::uint32_t>(at[1]) << 16 |
                             static_cast<std::uint32_t>(at[2]) << 8 | at[3];
  return static_cast<std::int32_t>(bits);
}

}  // namespace trajcal::can
