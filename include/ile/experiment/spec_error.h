#pragma once
#include <stdexcept>
#include <string>

namespace ile::experiment {

// A value of `key` (section.key) that the experiment cannot run with. what() is "key: reason".
class SpecError : public std::invalid_argument {
 public:
  SpecError(std::string key, const std::string& reason);
  const std::string& key() const { return key_; }
  const std::string& reason() const { return reason_; }

 private:
  std::string key_, reason_;
};

}  // namespace ile::experiment
