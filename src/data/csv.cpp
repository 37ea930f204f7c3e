#include "ile/data/csv.h"

#include "ile/data/error.h"

#include <string_view>

namespace ile::data {
namespace {

namespace fs = std::filesystem;

// Splits RFC 4180 text into records: a quoted field may hold commas, line breaks and "" for a quote; LF or
// CRLF ends a record; blank lines are skipped. Spaces and tabs around a field are dropped, as a hand-edited
// "path, label" header or value is meant without them; inside quotes they are kept.
class CsvParser {
 public:
  CsvParser(std::string text, const fs::path& file) : text_(std::move(text)), file_(file) {
    constexpr std::string_view kUtf8Bom = "\xEF\xBB\xBF";  // spreadsheets often write one
    if (std::string_view(text_).substr(0, kUtf8Bom.size()) == kUtf8Bom) pos_ = kUtf8Bom.size();
  }

  std::vector<CsvRecord> records() {
    std::vector<CsvRecord> records;
    while (pos_ < text_.size()) {
      CsvRecord record{line_, {}};
      bool first_quoted = false;
      do {
        skip_blanks();
        const bool quoted = pos_ < text_.size() && text_[pos_] == '"';
        if (record.fields.empty()) first_quoted = quoted;
        record.fields.push_back(quoted ? quoted_field(record.line) : unquoted_field());
      } while (consume(','));
      end_line();
      const bool blank = record.fields.size() == 1 && !first_quoted && record.fields[0].empty();
      if (!blank) records.push_back(std::move(record));
    }
    return records;
  }

 private:
  bool at_line_end() const {
    if (pos_ >= text_.size() || text_[pos_] == '\n') return true;
    return text_[pos_] == '\r' && (pos_ + 1 == text_.size() || text_[pos_ + 1] == '\n');
  }

  bool consume(char c) {
    if (pos_ >= text_.size() || text_[pos_] != c) return false;
    ++pos_;
    return true;
  }

  void skip_blanks() {
    while (consume(' ') || consume('\t')) {
    }
  }

  void end_line() {
    consume('\r');
    if (consume('\n')) ++line_;
  }

  std::string unquoted_field() {
    const std::size_t start = pos_;
    while (!at_line_end() && text_[pos_] != ',') {
      if (text_[pos_] == '"') {
        throw InputError(file_, line_,
                         "quote inside an unquoted field; quote the whole field and double the inner quote");
      }
      ++pos_;
    }
    std::size_t end = pos_;
    while (end > start && (text_[end - 1] == ' ' || text_[end - 1] == '\t')) --end;
    return text_.substr(start, end - start);
  }

  std::string quoted_field(std::size_t record_line) {
    ++pos_;  // opening quote
    std::string field;
    while (true) {
      if (pos_ >= text_.size()) throw InputError(file_, record_line, "unterminated quoted field");
      const char c = text_[pos_++];
      if (c == '"' && !consume('"')) break;
      if (c == '\n') ++line_;
      field += c;
    }
    skip_blanks();
    if (!at_line_end() && text_[pos_] != ',') {
      throw InputError(file_, line_, "unexpected text after a closing quote");
    }
    return field;
  }

  std::string text_;
  fs::path file_;
  std::size_t pos_ = 0;
  std::size_t line_ = 1;
};

}  // namespace

std::vector<CsvRecord> read_csv_records(std::string text, const fs::path& file) {
  return CsvParser(std::move(text), file).records();
}

}  // namespace ile::data
