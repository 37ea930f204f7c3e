// The README's key table is the key list's own (`ile run --help-keys markdown`), so it cannot drift.
#include "cli/ile_command.h"

#include <gtest/gtest.h>

#include <cstdlib>
#include <string>

namespace {

using ile::testing::read_text;
using ile::testing::run_ile;

TEST(ReadmeKeyTable, IsWhatTheKeyListSays) {
  const char* source = std::getenv("ILE_SOURCE_DIR");
  ASSERT_NE(source, nullptr) << "ILE_SOURCE_DIR is not set: run through ctest";
  const std::string readme = read_text(std::filesystem::path(source) / "README.md");
  const std::string begin = "<!-- keys: ile run --help-keys markdown -->\n", end = "<!-- /keys -->";
  const std::size_t from = readme.find(begin);
  ASSERT_NE(from, std::string::npos) << "README.md has no key table block";
  const std::size_t to = readme.find(end, from);
  ASSERT_NE(to, std::string::npos);
  const std::string table = readme.substr(from + begin.size(), to - from - begin.size());
  const auto generated = run_ile("run --help-keys markdown", "", "/dev/null");
  ASSERT_EQ(generated.status, 0) << generated.output;
  EXPECT_EQ(table, generated.output) << "README.md's key table is stale: run scripts/readme_keys.sh";
  EXPECT_NE(table.find("| `train.sync_batchnorm` | true | true, false | results |"), std::string::npos) << table;
  EXPECT_NE(table.find("| `run.seed` | 0 | [0, 4294967295] | results (a seed) |"), std::string::npos) << table;
}

TEST(ReadmeKeyTable, OnlyMarkdownIsOffered) {
  const auto command = run_ile("run --help-keys html");
  EXPECT_NE(command.status, 0);
  EXPECT_NE(command.output.find("markdown"), std::string::npos) << command.output;
}

}  // namespace
