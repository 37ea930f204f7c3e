#pragma once
#include <cstddef>
#include <filesystem>
#include <string>
#include <vector>

namespace ile::data {

struct CsvRecord {
  std::size_t line;  // 1-based line where the record starts
  std::vector<std::string> fields;
};

// Splits RFC 4180 text read from `file` into records: a quoted field may hold commas, line breaks and "" for a
// quote; LF or CRLF ends a record; blank lines are skipped; spaces and tabs around an unquoted field are dropped.
// Throws InputError naming file:line for a malformed quote.
std::vector<CsvRecord> read_csv_records(std::string text, const std::filesystem::path& file);

}  // namespace ile::data
