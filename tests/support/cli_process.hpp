#pragma once
// Runs the trajcal program as a child process for the end-to-end CLI tests: exit code, stdout
// and stderr, with stdin closed.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>

namespace trajcal::test {

struct CliResult {
  int code = -1;
  std::string out, err;
};

inline std::string read_text_file(const std::filesystem::path& p) {
  std::ifstream in(p);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

// `binary args` with stdout / stderr captured in files under `scratch`.
inline CliResult run_cli(const std::string& binary, const std::string& args,
                         const std::filesystem::path& scratch) {
  const std::filesystem::path out = scratch / "stdout.txt", err = scratch / "stderr.txt";
  const std::string cmd =
      binary + " " + args + " >" + out.string() + " 2>" + err.string() + " </dev/null";
  const int status = std::system(cmd.c_str());
  CliResult r;
  r.code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  r.out = read_text_file(out);
  r.err = read_text_file(err);
  return r;
}

// One scratch folder per test process (<tmp>/trajcal_<name>_<pid>), created fresh on first use
// and removed at exit.
inline const std::filesystem::path& cli_scratch_dir(const std::string& name) {
  struct Dir {
    std::filesystem::path path;
    explicit Dir(const std::string& n) {
      path = std::filesystem::temp_directory_path() /
             ("trajcal_" + n + "_" + std::to_string(::getpid()));
      std::filesystem::remove_all(path);
      std::filesystem::create_directories(path);
    }
    ~Dir() {
      std::error_code ec;
      std::filesystem::remove_all(path, ec);
    }
  };
  static const Dir dir(name);
  return dir.path;
}

inline int count_lines(const std::string& s) {
  int n = 0;
  for (char c : s) n += c == '\n';
  return n;
}

// The bad-input contract of every command: exit 2, nothing on stdout, exactly one error line
// "trajcal: error: ..." naming `needle`.
inline void expect_bad_input_result(const CliResult& r, const std::string& needle) {
  EXPECT_EQ(r.code, 2);
  EXPECT_EQ(r.out, "");
  EXPECT_EQ(count_lines(r.err), 1) << r.err;
  EXPECT_EQ(r.err.rfind("trajcal: error: ", 0), 0u) << r.err;
  EXPECT_NE(r.err.find(needle), std::string::npos) << "expected '" << needle << "' in: " << r.err;
}

}  // namespace trajcal::test
