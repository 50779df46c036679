#pragma once
// can-utils `candump -L` log files ("(1436509052.249713) can0 123#DEADBEEF"), the format
// canplayer replays and the executor writes. Timestamps are seconds.microseconds; frames use
// the cansend notation of to_candump_text (FD "123##<flags><data>", remote "123#R", error
// frames "20000xxx#..." with the CAN_ERR_FLAG bit).
#include <cstdint>
#include <cstdio>
#include <functional>
#include <string>
#include <vector>

#include "hardware/can_frame.hpp"
#include "hardware/can_transport.hpp"

namespace trajcal::can {

struct CandumpRecord {
  std::int64_t time_us = 0;  // [µs] the logged timestamp, exactly as written
  std::string interface;     // "can0"
  Frame frame;               // frame.timestamp = time_us · 1e-6 [s]
  int line = 0;              // 1-based line in the file (0 when not read from a file)
};

// One log line without the newline. Throws trajcal::Error naming the interface when it is
// empty or holds white space.
std::string format_candump_line(std::int64_t time_us, const std::string& interface,
                                const Frame& frame);
// Parses one line ("(sec.usec) iface frame", an optional trailing direction "R"/"T" accepted).
// Throws trajcal::Error (without a file location) when malformed.
CandumpRecord parse_candump_line(const std::string& line);

class CandumpWriter {
 public:
  // Creates (truncates) the file. Throws trajcal::Error "PATH: cannot create ..." on failure.
  explicit CandumpWriter(const std::string& path, std::string interface = "can0");
  ~CandumpWriter();
  CandumpWriter(const CandumpWriter&) = delete;
  CandumpWriter& operator=(const CandumpWriter&) = delete;

  // Writes frame with its own timestamp [s] (rounded to µs); formats into a fixed buffer,
  // the file is fully buffered (no allocation per frame).
  void write(const Frame& frame);
  void write(const Frame& frame, std::int64_t time_us);
  void flush();  // throws trajcal::Error on a write error (disk full, ...)
  long lines_written() const { return lines_; }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
  std::string interface_;
  std::FILE* file_ = nullptr;
  long lines_ = 0;
};

enum class MalformedLines {
  Throw,  // throw trajcal::Error "FILE:LINE: ..." at the first malformed line
  Skip,   // skip it and count it in malformed()
};

// Streams a log line by line. Empty lines and lines starting with '#' are skipped.
class CandumpReader {
 public:
  explicit CandumpReader(const std::string& path, MalformedLines policy = MalformedLines::Throw);
  ~CandumpReader();
  CandumpReader(const CandumpReader&) = delete;
  CandumpReader& operator=(const CandumpReader&) = delete;

  // The next record; false at the end of the file.
  bool next(CandumpRecord& record);
  long malformed() const { return malformed_; }
  // "FILE:LINE: <message>" of the last skipped line (Skip mode), empty when none.
  const std::string& last_malformed() const { return last_malformed_; }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
  MalformedLines policy_;
  std::FILE* file_ = nullptr;
  int line_number_ = 0;
  long malformed_ = 0;
  std::string last_malformed_;
  std::string line_;
};

std::vector<CandumpRecord> read_candump_log(const std::string& path,
                                            MalformedLines policy = MalformedLines::Throw,
                                            long* malformed = nullptr);

struct ReplayOptions {
  // Log time runs `speed` times faster than real time; <= 0 (or inf): as fast as possible.
  double speed = 1.0;
  std::string interface;  // replay only frames logged on this interface; empty: all
  // Waits until `offset_s` after the replay start (offset = (t − t_first) / speed). Default:
  // clock_nanosleep on CLOCK_MONOTONIC with absolute deadlines (no drift). Tests inject one.
  std::function<void(double offset_s)> wait_until;
  double would_block_retry_s = 1.0;  // keep retrying a full transmit queue this long [s]
};

struct ReplayResult {
  long frames_sent = 0;
  long frames_skipped = 0;    // other interfaces, error frames (they cannot be sent)
  long malformed = 0;         // Skip mode of the reader
  double log_duration_s = 0;  // last − first replayed timestamp
};

// Sends the log's frames onto `out` (each with frame.timestamp = its logged time), honouring
// the logged inter-frame gaps scaled by the speed. Throws trajcal::Error "FILE:LINE: ..."
// when a send fails (bus-off, closed, ...) or the reader throws.
ReplayResult replay_candump(CandumpReader& reader, Transport& out,
                            const ReplayOptions& options = {});
ReplayResult replay_candump_file(const std::string& path, Transport& out,
                                 const ReplayOptions& options = {},
                                 MalformedLines policy = MalformedLines::Throw);

}  // namespace trajcal::can
