// docs/architecture.md names the file of each pass and stage: every path it names exists, and
// every source folder of dem/ it is about is named (a newcomer's map that cannot go stale).

#include <catch2/catch.hpp>

#include <filesystem>
#include <regex>
#include <set>
#include <string>

#include "cli_helpers.h"

namespace fs = std::filesystem;

TEST_CASE("docs/architecture.md: every file it names exists, every dem/ folder is named") {
  const fs::path root = SPREADLAB_SOURCE_DIR;
  const std::string text = spreadlab::testing::Slurp(root / "docs" / "architecture.md");
  REQUIRE_FALSE(text.empty());
  // Paths in backticks: `dem/engine.h`, `pipeline/cli_*.cpp` (a glob: some file matches it).
  const std::regex path_re("`((?:dem|pipeline|layer|xray|calibration|db|tests|bench)/[^`]*)`");
  std::set<std::string> named;
  int checked = 0;
  for (auto it = std::sregex_iterator(text.begin(), text.end(), path_re);
       it != std::sregex_iterator(); ++it) {
    const std::string p = (*it)[1];
    INFO(p);
    const auto star = p.find('*');
    if (star == std::string::npos) {
      CHECK(fs::exists(root / p));
    } else {
      const fs::path dir = (root / p).parent_path();
      const std::string head = fs::path(p.substr(0, star)).filename().string();
      const std::string tail = p.substr(star + 1);
      bool any = false;
      for (const auto& e : fs::directory_iterator(dir)) {
        const std::string f = e.path().filename().string();
        any = any || (f.rfind(head, 0) == 0 && f.size() >= head.size() + tail.size() &&
                      f.compare(f.size() - tail.size(), tail.size(), tail) == 0);
      }
      CHECK(any);
    }
    named.insert(p);
    ++checked;
  }
  CHECK(checked >= 30);
  // Every folder of dem/ holding code is named (a new pass gets its row).
  for (const auto& e : fs::directory_iterator(root / "dem")) {
    if (!e.is_directory()) continue;
    const std::string folder = "dem/" + e.path().filename().string() + "/";
    bool mentioned = false;
    for (const std::string& p : named) mentioned = mentioned || p.rfind(folder, 0) == 0;
    INFO(folder);
    CHECK(mentioned);
  }
}
