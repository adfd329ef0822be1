#pragma once
// Helpers shared by the records/, bank/ and admit/ tests: a fresh temp directory per test, a
// file's lines, running the Debian python3 (with numpy) as an oracle, and hashing a whole
// directory tree.
#include <sys/wait.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <string>
#include <vector>

#include "failbank/records/file_io.hpp"
#include "failbank/records/sha256.hpp"

namespace failbank::test {

namespace fs = std::filesystem;

/// A fresh, empty directory under $FAILBANK_TEST_TMP (or /tmp) named after `tag`.
inline fs::path fresh_dir(const std::string& tag) {
  const char* base = std::getenv("FAILBANK_TEST_TMP");
  fs::path root = base ? fs::path(base) : fs::temp_directory_path() / "failbank-tests";
  fs::path p = root / (tag + "-" + records::detail::unique_suffix());
  fs::remove_all(p);
  fs::create_directories(p);
  return p;
}

/// The lines of a text file (without their newlines), and a file written from lines (each
/// followed by a newline): what the store-format tests edit by hand.
inline std::vector<std::string> read_lines(const fs::path& p) {
  std::vector<std::string> out;
  std::ifstream in(p);
  for (std::string l; std::getline(in, l);) out.push_back(l);
  return out;
}
inline void write_lines(const fs::path& p, const std::vector<std::string>& lines) {
  std::ofstream out(p, std::ios::trunc | std::ios::binary);
  for (const auto& l : lines) out << l << '\n';
}

struct PyResult {
  int exit_code = -1;
  std::string out;
};

/// Run `script` with FAILBANK_PYTHON (Debian python3 with numpy), capturing stdout.
inline PyResult run_python(const fs::path& dir, const std::string& script) {
  const fs::path file = dir / "oracle.py";
  {
    std::ofstream f(file);
    f << script;
  }
  const std::string cmd = std::string(FAILBANK_PYTHON) + " " + file.string() + " 2>&1";
  PyResult r;
  FILE* p = ::popen(cmd.c_str(), "r");
  if (!p) return r;
  char buf[4096];
  std::size_t n;
  while ((n = std::fread(buf, 1, sizeof(buf), p)) > 0) r.out.append(buf, n);
  const int st = ::pclose(p);
  r.exit_code = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return r;
}

/// relative path -> sha256 of bytes (files) or "-> target" (symlinks), for the whole tree.
inline std::map<std::string, std::string> tree_digest(const fs::path& root) {
  std::map<std::string, std::string> out;
  for (auto it = fs::recursive_directory_iterator(root); it != fs::recursive_directory_iterator(); ++it) {
    const auto rel = fs::relative(it->path(), root).string();
    if (it->is_symlink()) {
      out[rel] = "-> " + fs::read_symlink(it->path()).string();
      it.disable_recursion_pending();
    } else if (it->is_regular_file()) {
      out[rel] = records::sha256_hex(records::detail::read_file(it->path()));
    } else if (it->is_directory()) {
      out[rel] = "dir";
    }
  }
  return out;
}

}  // namespace failbank::test
