// problems/text_files: CSV cells and the atomic write.
#include "problems/text_files.hpp"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <sstream>

#include "problems/error.hpp"
#include "tests/support/temp_dir.hpp"

namespace trajcal::test {
namespace {

std::string read(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

TEST(TextFiles, TrimAndSplitCsvCells) {
  EXPECT_EQ(trim_blanks("  a b\t\r"), "a b");
  EXPECT_EQ(trim_blanks(" \t "), "");
  EXPECT_EQ(split_csv_line(" x , 1.5,y\r"), (std::vector<std::string>{"x", "1.5", "y"}));
  EXPECT_EQ(split_csv_line("a,,b,"), (std::vector<std::string>{"a", "", "b", ""}));
  EXPECT_TRUE(split_csv_line("").empty());
}

TEST(TextFiles, AtomicWriteReplacesTheWholeFileAndLeavesNoTemporary) {
  TempDir dir;
  const std::string path = (dir.path() / "out.csv").string();
  write_file_atomically(path, "first\n");
  write_file_atomically(path, "second, longer\n");
  EXPECT_EQ(read(path), "second, longer\n");
  int files = 0;
  for (const auto& entry : std::filesystem::directory_iterator(dir.path())) {
    (void)entry;
    ++files;
  }
  EXPECT_EQ(files, 1);
}

TEST(TextFiles, AtomicWriteIntoAMissingFolderNamesTheFile) {
  TempDir dir;
  const std::string path = (dir.path() / "no" / "such" / "out.csv").string();
  try {
    write_file_atomically(path, "x");
    FAIL() << "no error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
  }
  EXPECT_FALSE(std::filesystem::exists(path));
}

}  // namespace
}  // namespace trajcal::test
