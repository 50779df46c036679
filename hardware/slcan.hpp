#pragma once
// SLCAN (Lawicel ASCII) transport over a serial line: USB-CAN adapters (CANable, USBtin,
// Lawicel CANUSB) or a pseudo-terminal (SlcanEmulator). Classic CAN only.
//
// Opening: "\r\r\r" (flush a half-typed command), "C\r", "S<n>\r" for the bit rate
// (S0..S8 = 10k, 20k, 50k, 100k, 125k, 250k, 500k, 800k, 1M bit/s), "Z1\r" or "Z0\r"
// (timestamps), "O\r". S, Z1 and O must be answered "\r"; a BEL ("\a") or no answer throws
// trajcal::Error naming the command (C and Z0 may be refused: already closed, no timestamps).
// Frames: "tIIILDD..", "TIIIIIIIILDD..", "rIIIL", "RIIIIIIIIL", each optionally followed by a
// 4-hex-digit timestamp [ms, wraps at 60000]. send does not wait for the adapter's "z\r"/"Z\r";
// receive skips those, counts a BEL in counters().adapter_errors (returning Error), and counts
// undecodable lines in counters().malformed and drops them. send/receive use fixed buffers (no
// allocation).
#include <sys/types.h>

#include <cstdint>
#include <string>

#include "hardware/can_transport.hpp"

namespace trajcal::can {

// 'S' command digit for a bit rate [bit/s], -1 when SLCAN has none.
int slcan_bitrate_code(int bitrate);
// Bit rate [bit/s] of an 'S' command digit 0..8, -1 otherwise.
int slcan_bitrate_of_code(int code);

// Encodes a classic frame as an SLCAN line without the '\r' into out (at least 32 chars);
// returns the length, or -1 for frames SLCAN cannot carry (FD, error frames).
// timestamp_ms < 0: no timestamp field.
int encode_slcan_frame(const Frame& frame, int timestamp_ms, char* out);
// Decodes one line (without '\r'). Returns false for anything malformed. timestamp_ms is set
// to the timestamp field or -1 when the line has none.
bool decode_slcan_frame(const char* line, int length, Frame& frame, int& timestamp_ms);

class SlcanTransport final : public Transport {
 public:
  struct Options {
    int bitrate = 1000000;           // [bit/s] CAN bit rate, one of the S0..S8 rates
    int serial_baud = 115200;        // [baud] UART adapters; ignored by USB CDC and ptys
    bool timestamps = false;         // send Z1 and decode the adapter's timestamps
    double command_timeout_s = 1.0;  // wait for the adapter's answer to each command
  };

  // Opens the serial device (raw mode) and the CAN channel. Throws trajcal::Error.
  SlcanTransport(const std::string& device, Options options);
  // Uses an already open serial descriptor (takes ownership; closes it on destruction).
  SlcanTransport(int fd, const std::string& label, Options options);
  ~SlcanTransport() override;  // sends "C\r" and closes
  SlcanTransport(const SlcanTransport&) = delete;
  SlcanTransport& operator=(const SlcanTransport&) = delete;

  TransportStatus send(const Frame& frame) override;
  TransportStatus receive(Frame& frame, double timeout_s) override;
  std::string name() const override { return name_; }
  const std::string& last_error() const override { return last_error_; }
  const TransportCounters& counters() const override { return counters_; }

  // Sends one command (without '\r') and returns the adapter's answer line (without '\r',
  // e.g. "V1013" for "V", "" for a plain OK). Throws trajcal::Error on BEL or no answer.
  // Frame lines arriving meanwhile are dropped.
  std::string command(const std::string& text);

 private:
  enum class LineKind { None, Line, Bell };
  void open_channel();
  ssize_t write_some(const char* bytes, int length);
  bool write_all(const char* bytes, int length, double timeout_s);
  // Next complete line from the receive buffer (reading the fd until deadline).
  LineKind next_line(double deadline_s, bool& closed);
  LineKind take_buffered_line();
  double unwrap_timestamp(int timestamp_ms);

  std::string name_;
  Options options_;
  int fd_ = -1;
  bool fd_is_socket_ = false;  // tests drive the transport through a socketpair
  bool open_ = false;
  std::string last_error_;
  TransportCounters counters_;

  static constexpr int kReadBufferSize = 1024;
  static constexpr int kLineCapacity = 64;
  char read_buffer_[kReadBufferSize];
  int read_begin_ = 0, read_end_ = 0;
  char line_[kLineCapacity];
  int partial_length_ = 0;  // characters of the line being received
  int line_length_ = 0;     // length of the last complete line in line_
  bool line_overflow_ = false;
  int last_timestamp_ms_ = -1;
  std::int64_t timestamp_wraps_ = 0;
};

}  // namespace trajcal::can
