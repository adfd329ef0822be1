// The durable writers of records/file_io.hpp on a real write failure: a forked child lowers
// RLIMIT_FSIZE (with SIGXFSZ ignored, so write(2) fails with EFBIG instead of killing it) and
// writes past the limit. The fork keeps the limit out of the test process, and it works the same
// as root (root is not exempt from RLIMIT_FSIZE) and in a plain container (no mount needed).
#include <catch2/catch.hpp>

#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <csignal>
#include <filesystem>
#include <functional>
#include <set>
#include <string>

#include "failbank/records/file_io.hpp"
#include "test_support.hpp"

namespace fs = std::filesystem;
namespace detail = failbank::records::detail;

namespace {

constexpr rlim_t kLimitBytes = 4096;

struct ChildOutcome {
  enum Kind { kNoThrow, kIoError, kOtherThrow, kCrashed } kind = kCrashed;
  std::string message;  ///< what() of the exception the child caught
};

/// Run `fn` in a forked child whose file-size limit is `limit` bytes; report how it ended.
ChildOutcome run_with_fsize_limit(rlim_t limit, const std::function<void()>& fn) {
  int fds[2];
  REQUIRE(::pipe(fds) == 0);
  const pid_t pid = ::fork();
  REQUIRE(pid >= 0);
  if (pid == 0) {
    ::close(fds[0]);
    std::signal(SIGXFSZ, SIG_IGN);
    const rlimit rl{limit, limit};
    if (::setrlimit(RLIMIT_FSIZE, &rl) != 0) ::_exit(10);
    int code = ChildOutcome::kNoThrow;
    std::string msg;
    try {
      fn();
    } catch (const failbank::io_error& e) {
      code = ChildOutcome::kIoError;
      msg = e.what();
    } catch (const std::exception& e) {
      code = ChildOutcome::kOtherThrow;
      msg = e.what();
    }
    // A pipe is not a regular file, so the limit does not apply to it.
    const char* d = msg.data();
    std::size_t left = msg.size();
    while (left > 0) {
      const ssize_t n = ::write(fds[1], d, left);
      if (n <= 0) break;
      d += n;
      left -= static_cast<std::size_t>(n);
    }
    ::close(fds[1]);
    ::_exit(code);  // no atexit handlers, no Catch2 reporting from the child
  }
  ::close(fds[1]);
  ChildOutcome out;
  char buf[512];
  for (;;) {
    const ssize_t n = ::read(fds[0], buf, sizeof(buf));
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;
    out.message.append(buf, static_cast<std::size_t>(n));
  }
  ::close(fds[0]);
  int status = 0;
  REQUIRE(::waitpid(pid, &status, 0) == pid);
  if (WIFEXITED(status) && WEXITSTATUS(status) <= ChildOutcome::kOtherThrow)
    out.kind = static_cast<ChildOutcome::Kind>(WEXITSTATUS(status));
  else
    out.kind = ChildOutcome::kCrashed;
  return out;
}

std::set<std::string> names_in(const fs::path& dir) {
  std::set<std::string> out;
  for (const auto& e : fs::directory_iterator(dir)) out.insert(e.path().filename().string());
  return out;
}

std::string big_payload() { return std::string(16 * kLimitBytes, 'x'); }

}  // namespace

TEST_CASE("write_new_file removes the file it created when a write fails", "[records][file_io]") {
  const fs::path dir = failbank::test::fresh_dir("file_io-new");
  const fs::path p = dir / "new.bin";
  for (const bool durable : {false, true}) {
    const ChildOutcome r = run_with_fsize_limit(kLimitBytes, [&] { detail::write_new_file(p, big_payload(), durable); });
    INFO(r.message);
    REQUIRE(r.kind == ChildOutcome::kIoError);
    CHECK(r.message.find(p.string()) != std::string::npos);
    CHECK(r.message.find("write failed") != std::string::npos);
    CHECK(names_in(dir).empty());  // no half-written new.bin (a later O_EXCL create would fail on it)
  }
}

TEST_CASE("atomic_write_file leaves no temp file and the old destination intact when a write fails",
          "[records][file_io]") {
  const fs::path dir = failbank::test::fresh_dir("file_io-atomic");
  const fs::path dest = dir / "result.json";
  const std::string old_bytes = "{\"old\":true}\n";
  detail::atomic_write_file(dest, old_bytes, false);
  for (const bool durable : {false, true}) {
    const ChildOutcome r =
        run_with_fsize_limit(kLimitBytes, [&] { detail::atomic_write_file(dest, big_payload(), durable); });
    INFO(r.message);
    REQUIRE(r.kind == ChildOutcome::kIoError);
    CHECK(r.message.find(dest.string()) != std::string::npos);  // the destination, not only the temp name
    CHECK(r.message.find("write failed") != std::string::npos);
    CHECK(names_in(dir) == std::set<std::string>{"result.json"});
    CHECK(detail::read_file(dest) == old_bytes);
  }
}

TEST_CASE("A write under the file-size limit still succeeds in the limited child", "[records][file_io]") {
  // The control for the two cases above: the limit, not something else in the child, makes them fail.
  const fs::path dir = failbank::test::fresh_dir("file_io-control");
  const fs::path dest = dir / "result.json";
  detail::atomic_write_file(dest, "old\n", false);
  const std::string small(kLimitBytes / 2, 'y');
  const ChildOutcome r = run_with_fsize_limit(kLimitBytes, [&] { detail::atomic_write_file(dest, small, true); });
  INFO(r.message);
  REQUIRE(r.kind == ChildOutcome::kNoThrow);
  CHECK(names_in(dir) == std::set<std::string>{"result.json"});
  CHECK(detail::read_file(dest) == small);
}

TEST_CASE("write_new_file refuses an existing path and leaves it untouched", "[records][file_io]") {
  const fs::path dir = failbank::test::fresh_dir("file_io-excl");
  const fs::path p = dir / "MANIFEST.json";
  detail::write_new_file(p, "first", false);
  try {
    detail::write_new_file(p, "second", false);
    FAIL("write_new_file overwrote an existing file");
  } catch (const failbank::io_error& e) {
    CHECK(std::string(e.what()).find(p.string()) != std::string::npos);
  }
  CHECK(detail::read_file(p) == "first");
  CHECK(names_in(dir) == std::set<std::string>{"MANIFEST.json"});
}

TEST_CASE("atomic_write_file replaces the destination and removes its temp file when the rename fails",
          "[records][file_io]") {
  const fs::path dir = failbank::test::fresh_dir("file_io-rename");
  const fs::path dest = dir / "out.txt";
  detail::atomic_write_file(dest, "a long first version\n", true);
  detail::atomic_write_file(dest, "v2\n", true);
  CHECK(detail::read_file(dest) == "v2\n");
  CHECK(names_in(dir) == std::set<std::string>{"out.txt"});

  // A file cannot be renamed over a non-empty directory (EISDIR/ENOTEMPTY, also as root).
  const fs::path blocked = dir / "blocked";
  fs::create_directories(blocked / "inside");
  try {
    detail::atomic_write_file(blocked, "x", true);
    FAIL("rename over a directory succeeded");
  } catch (const failbank::io_error& e) {
    CHECK(std::string(e.what()).find(blocked.string()) != std::string::npos);
  }
  CHECK(names_in(dir) == std::set<std::string>{"out.txt", "blocked"});
}
