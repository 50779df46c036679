#pragma once
// A CAN frame (classic CAN 2.0A/B and CAN FD) as every transport, protocol and log in
// hardware/ sees it. Plain value type, no allocation.
#include <array>
#include <cstdint>
#include <string>

namespace trajcal::can {

struct Frame {
  std::uint32_t id = 0;         // 11-bit (standard) or 29-bit (extended) identifier
  bool extended = false;        // 29-bit identifier
  bool remote = false;          // RTR (classic only, no data; size = the requested length 0..8)
  bool fd = false;              // CAN FD frame (up to 64 data bytes)
  bool bitrate_switch = false;  // FD: BRS flag
  bool error = false;           // an error frame reported by the transport (id = error class)
  std::uint8_t size = 0;  // data length in bytes: 0..8 classic, FD one of 0..8,12,16,20,24,32,48,64
  std::array<std::uint8_t, 64> data{};
  double timestamp = 0.0;  // [s] receive time (transport clock), 0 when unknown
};

// Throws trajcal::Error naming the field when the frame is not well-formed (id beyond 11/29
// bits, size not a valid (FD) length, remote with data or FD, ...).
void validate(const Frame& frame);

// Valid FD data lengths; round a length up to the next one (for padding).
bool is_valid_fd_size(int size);
int fd_size_at_least(int size);

// "123#DEADBEEF" / "12345678#..." / "123#R" / "123##1DEADBEEF" (can-utils cansend / candump -L
// notation). parse throws trajcal::Error with the text and the position on malformed input.
std::string to_candump_text(const Frame& frame);
// The same text into out without allocating; returns its length (no terminating NUL needed).
constexpr int kCandumpTextCapacity = 144;
int format_candump_text(const Frame& frame, char (&out)[kCandumpTextCapacity]);
Frame parse_candump_text(const std::string& text);

// Bus time of one frame, for bus budgeting. Classic CAN: SOF to the end of the 3-bit
// intermission, 47 + 8·size bits (11-bit id) or 67 + 8·size (29-bit), plus worst-case bit
// stuffing floor((34 or 54 + 8·size − 1) / 4) when asked (Davis et al. 2007). CAN FD (ISO
// 11898-1:2015): arbitration and data phases, stuff-bit count field, CRC-17/21 with fixed stuff
// bits. Error frames count as one error flag + delimiter + intermission (23 bits).
struct FrameBitCount {
  double nominal = 0;  // bits sent at the nominal (arbitration) bit rate
  double data = 0;     // bits sent at the data bit rate (FD frames with bitrate_switch only)
};
FrameBitCount frame_bit_count(const Frame& frame, bool worst_case_stuffing);
double frame_bits(const Frame& frame, bool worst_case_stuffing);  // nominal + data
// [s] at bitrate [bit/s] (and data_bitrate for the FD data phase; <= 0: same as bitrate),
// with worst-case stuffing. Throws trajcal::Error for a bitrate <= 0.
double frame_time_s(const Frame& frame, int bitrate, int data_bitrate = 0);

// Big-endian helpers (the ODRI payload layout).
void put_int32_be(std::uint8_t* at, std::int32_t value);
std::int32_t get_int32_be(const std::uint8_t* at);

}  // namespace trajcal::can
