#include "layer/text.h"

#include <algorithm>
#include <cstdarg>
#include <cstdio>

namespace spreadlab {

void Appendf(std::string& out, const char* format, ...) {
  char buf[2048];
  va_list args;
  va_start(args, format);
  const int n = std::vsnprintf(buf, sizeof buf, format, args);
  va_end(args);
  if (n > 0) out.append(buf, std::min<std::size_t>(static_cast<std::size_t>(n), sizeof buf - 1));
}

}  // namespace spreadlab
