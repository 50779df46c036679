#pragma once
// Small text-file helpers shared by every CSV / YAML / JSON reader and writer: CSV cells and
// the atomic write (readers of an output see the old file or the whole new one, never a part).
#include <string>
#include <vector>

namespace trajcal {

// `s` without leading / trailing blanks (space, tab, CR).
std::string trim_blanks(const std::string& s);

// One CSV line split at commas, each cell trimmed; a trailing comma gives a last empty cell.
// (No quoting: our CSV files hold numbers and plain names.)
std::vector<std::string> split_csv_line(const std::string& line);

// Writes `content` to a temporary file next to `path` (".NAME.tmp-PID-N-RANDOM"), syncs it and
// renames it over `path`. Thread- and process-safe. Throws trajcal::Error naming the file and
// the reason; the temporary file is removed on failure.
void write_file_atomically(const std::string& path, const std::string& content);

}  // namespace trajcal
