// eval/atomic_file.hpp: the results and loop-marker writer (a wrapper over records/file_io.hpp).
#include <catch2/catch.hpp>

#include <cstdlib>
#include <filesystem>
#include <functional>
#include <set>
#include <string>

#include "failbank/eval/atomic_file.hpp"

#include "test_dir.hpp"

namespace fs = std::filesystem;
using failbank::eval::read_file;
using failbank::eval::write_file_atomic;

namespace {
fs::path atomic_test_dir(const std::string& name) { return failbank::test::eval_test_dir(name); }

std::set<std::string> names_in(const fs::path& dir) {
  std::set<std::string> out;
  for (const auto& e : fs::directory_iterator(dir)) out.insert(e.path().filename().string());
  return out;
}

std::string what_of(const std::function<void()>& fn) {
  try {
    fn();
  } catch (const failbank::io_error& e) {
    return e.what();
  }
  FAIL("no io_error thrown");
  return {};
}
}  // namespace

TEST_CASE("write_file_atomic writes the bytes as given and creates parent directories", "[eval][atomic_file]") {
  const fs::path dir = atomic_test_dir("atomic-write");
  const fs::path p = dir / "round_1" / "eval" / "cell.json";
  std::string bytes = "line one\r\nline two\n";
  bytes.push_back('\0');
  bytes += "\xff after a NUL";
  write_file_atomic(p, bytes);
  CHECK(read_file(p) == bytes);
  CHECK(names_in(p.parent_path()) == std::set<std::string>{"cell.json"});
}

TEST_CASE("write_file_atomic overwrites with shorter content and leaves no temp file", "[eval][atomic_file]") {
  const fs::path dir = atomic_test_dir("atomic-overwrite");
  const fs::path p = dir / "summary.json";
  write_file_atomic(p, std::string(10000, 'a'));
  write_file_atomic(p, "{}\n");
  CHECK(read_file(p) == "{}\n");
  write_file_atomic(p, "");
  CHECK(read_file(p).empty());
  CHECK(fs::file_size(p) == 0);
  CHECK(names_in(dir) == std::set<std::string>{"summary.json"});
}

TEST_CASE("write_file_atomic on an unwritable destination throws naming it and leaves no temp file",
          "[eval][atomic_file]") {
  const fs::path dir = atomic_test_dir("atomic-unwritable");
  // A non-empty directory where the file should go: rename(2) refuses, also as root.
  const fs::path blocked = dir / "report.md";
  fs::create_directories(blocked / "inside");
  const std::string msg = what_of([&] { write_file_atomic(blocked, "# report\n"); });
  CHECK(msg.find(blocked.string()) != std::string::npos);
  CHECK(names_in(dir) == std::set<std::string>{"report.md"});
  CHECK(fs::is_directory(blocked / "inside"));

  // A regular file where a parent directory should be: the directory cannot be created.
  const fs::path file_as_dir = dir / "marker";
  write_file_atomic(file_as_dir, "old\n");
  const fs::path below = file_as_dir / "derive.done.json";
  const std::string msg2 = what_of([&] { write_file_atomic(below, "{}\n"); });
  CHECK(msg2.find(file_as_dir.string()) != std::string::npos);
  CHECK(read_file(file_as_dir) == "old\n");
  CHECK(names_in(dir) == std::set<std::string>{"report.md", "marker"});
}

TEST_CASE("read_file on a missing file throws io_error naming it", "[eval][atomic_file]") {
  const fs::path p = atomic_test_dir("atomic-read") / "absent.json";
  const std::string msg = what_of([&] { (void)read_file(p); });
  CHECK(msg.find(p.string()) != std::string::npos);
}
