#pragma once
// Reads an executor's per-cycle log (hardware/executor.hpp, hardware/pcr_executor.hpp): the
// "# key: value" header lines, the CSV header and rows, and whether "# end: ..." closes it.
// For the executor tests. Header-only.
#include <gtest/gtest.h>

#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

namespace trajcal::test {

struct ExecutorLog {
  std::map<std::string, std::string> comments;  // "# key: value" (last one wins)
  std::string stop_reason;                      // comments["stop_reason"]
  long declared_cycles = -1;                    // comments["cycles"]
  bool has_end = false;                         // a "# end: ..." line
  long rows = 0;
  std::vector<std::string> header;
  std::vector<std::vector<std::string>> cells;
  // Index of a CSV column; a test failure (and 0) when there is none.
  int column(const std::string& name) const {
    for (std::size_t c = 0; c < header.size(); ++c)
      if (header[c] == name) return static_cast<int>(c);
    ADD_FAILURE() << "no column " << name;
    return 0;
  }
};

inline ExecutorLog read_executor_log(const std::string& path) {
  ExecutorLog log;
  std::ifstream in(path);
  EXPECT_TRUE(in) << path;
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("# ", 0) == 0) {
      const std::size_t colon = line.find(": ");
      if (colon != std::string::npos)
        log.comments[line.substr(2, colon - 2)] = line.substr(colon + 2);
      if (line.rfind("# end: ", 0) == 0) log.has_end = true;
      continue;
    }
    if (line.empty() || line[0] == '#') continue;
    std::vector<std::string> cells;
    std::stringstream ss(line);
    std::string cell;
    while (std::getline(ss, cell, ',')) cells.push_back(cell);
    if (log.header.empty()) {
      log.header = cells;
    } else {
      ++log.rows;
      log.cells.push_back(cells);
    }
  }
  if (auto it = log.comments.find("stop_reason"); it != log.comments.end())
    log.stop_reason = it->second;
  if (auto it = log.comments.find("cycles"); it != log.comments.end())
    log.declared_cycles = std::stol(it->second);
  return log;
}

}  // namespace trajcal::test
