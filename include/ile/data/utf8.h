#pragma once
#include <string_view>

namespace ile::data {

// True for well-formed UTF-8 (no overlong forms, surrogates or code points above U+10FFFF). Labels and paths
// end up in JSON, which must be UTF-8: a label that is not is refused where it is read, naming the line.
bool is_valid_utf8(std::string_view text);

}  // namespace ile::data
