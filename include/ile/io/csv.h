#pragma once
#include <string>

namespace ile::io {

// RFC 4180: a field with a comma, quote or line break is quoted, its quotes doubled.
std::string csv_field(const std::string& text);

}  // namespace ile::io
