#pragma once
// Starts tests/serve/openpi_server.py on 127.0.0.1 with an OS-picked free port and stops it
// again (only this process, by its pid).
#include <poll.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

namespace failbank::test {

class ServerProcess {
 public:
  explicit ServerProcess(std::vector<std::string> args) {
    int fds[2];
    if (::pipe(fds) != 0) throw std::runtime_error("pipe failed");
    std::vector<std::string> argv{FAILBANK_PYTHON, std::string(FAILBANK_TEST_SOURCE_DIR) + "/tests/serve/openpi_server.py", "--port", "0"};
    argv.insert(argv.end(), args.begin(), args.end());
    pid_ = ::fork();
    if (pid_ < 0) throw std::runtime_error("fork failed");
    if (pid_ == 0) {
      ::dup2(fds[1], 1);
      ::close(fds[0]);
      ::close(fds[1]);
      std::vector<char*> cargv;
      for (auto& a : argv) cargv.push_back(a.data());
      cargv.push_back(nullptr);
      ::execv(cargv[0], cargv.data());
      ::_exit(127);
    }
    ::close(fds[1]);
    out_ = fds[0];
    std::string line;
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(20);
    while (line.find('\n') == std::string::npos) {
      pollfd p{out_, POLLIN, 0};
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now()).count();
      if (left <= 0 || ::poll(&p, 1, static_cast<int>(left)) <= 0) {
        stop();
        throw std::runtime_error("openpi_server.py did not report its port");
      }
      char buf[256];
      const auto n = ::read(out_, buf, sizeof buf);
      if (n <= 0) {
        stop();
        throw std::runtime_error("openpi_server.py exited before reporting its port");
      }
      line.append(buf, static_cast<std::size_t>(n));
    }
    if (line.rfind("PORT ", 0) != 0) {
      stop();
      throw std::runtime_error("unexpected server output: " + line);
    }
    port_ = static_cast<std::uint16_t>(std::stoi(line.substr(5)));
  }
  ServerProcess(const ServerProcess&) = delete;
  ServerProcess& operator=(const ServerProcess&) = delete;
  ~ServerProcess() { stop(); }

  std::uint16_t port() const { return port_; }
  pid_t pid() const { return pid_; }

  /// SIGKILL (a crash) and reap.
  void kill_now() { signal_and_reap(SIGKILL); }
  void stop() { signal_and_reap(SIGTERM); }

 private:
  void signal_and_reap(int sig) {
    if (pid_ > 0) {
      ::kill(pid_, sig);
      int status = 0;
      ::waitpid(pid_, &status, 0);
      pid_ = -1;
    }
    if (out_ >= 0) {
      ::close(out_);
      out_ = -1;
    }
  }
  pid_t pid_ = -1;
  int out_ = -1;
  std::uint16_t port_ = 0;
};

}  // namespace failbank::test
