#pragma once
// Kill-at-every-syscall harness for the writers' crash tests: run a body in a forked child traced
// with ptrace (all its threads: PTRACE_O_TRACECLONE), count the syscall entries of the whole
// process, and SIGKILL it on entry to syscall number k, so the syscall and everything after it
// never happens. Running k = 1, 2, … N (N = the count of a run to completion) kills the writer at
// every syscall it makes: every write, fsync, rename and unlink of its publish. Linux only; the
// child is killed with its tracer (PTRACE_O_EXITKILL).
#include <signal.h>
#include <sys/ptrace.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstddef>
#include <exception>
#include <functional>
#include <map>

namespace failbank::test {

struct TracedRun {
  std::size_t syscalls = 0;  ///< syscall entries seen (up to and including the fatal one)
  bool killed = false;       ///< true: SIGKILLed at entry `kill_at`; false: ran to its end
  int exit_code = -1;        ///< when not killed
};

/// Run `body` in a traced child; kill it on entry to syscall `kill_at` (1-based; 0 = never).
/// The body's exceptions become exit code 2.
inline TracedRun run_traced(const std::function<void()>& body, std::size_t kill_at) {
  TracedRun out;
  const pid_t pid = ::fork();
  if (pid < 0) return out;
  if (pid == 0) {
    ::ptrace(PTRACE_TRACEME, 0, nullptr, nullptr);
    ::raise(SIGSTOP);
    int code = 0;
    try {
      body();
    } catch (const std::exception&) {
      code = 2;
    }
    ::_exit(code);
  }
  int st = 0;
  ::waitpid(pid, &st, 0);  // the SIGSTOP above
  ::ptrace(PTRACE_SETOPTIONS, pid, nullptr,
           reinterpret_cast<void*>(static_cast<long>(PTRACE_O_TRACESYSGOOD | PTRACE_O_TRACECLONE | PTRACE_O_EXITKILL)));
  ::ptrace(PTRACE_SYSCALL, pid, nullptr, nullptr);
  std::map<pid_t, bool> in_syscall;  // per thread: between entry and exit stop
  bool killing = false;
  for (;;) {
    const pid_t w = ::waitpid(-1, &st, __WALL);
    if (w < 0) break;
    if (WIFEXITED(st) || WIFSIGNALED(st)) {
      in_syscall.erase(w);
      if (w == pid) {
        if (WIFEXITED(st) && !killing) out.exit_code = WEXITSTATUS(st);
        break;
      }
      continue;
    }
    if (!WIFSTOPPED(st)) continue;
    const int sig = WSTOPSIG(st);
    long deliver = 0;
    if (sig == (SIGTRAP | 0x80)) {
      bool& in = in_syscall[w];
      in = !in;
      if (in && !killing) {
        ++out.syscalls;
        if (kill_at != 0 && out.syscalls == kill_at) {
          ::kill(pid, SIGKILL);  // the thread is stopped at the entry: the call never runs
          killing = true;
          out.killed = true;
          continue;  // SIGKILL ends every thread; no resume needed
        }
      }
    } else if (sig == SIGTRAP && (st >> 16) != 0) {
      // PTRACE_EVENT_CLONE etc.: resume without a signal.
    } else if (sig == SIGSTOP && !in_syscall.count(w)) {
      in_syscall[w] = false;  // a new thread's first stop
    } else {
      deliver = sig;
    }
    if (!killing) ::ptrace(PTRACE_SYSCALL, w, nullptr, reinterpret_cast<void*>(deliver));
  }
  return out;
}

}  // namespace failbank::test
