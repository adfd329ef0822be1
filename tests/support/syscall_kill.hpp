// Kill-at-every-syscall harness for the writers' crash tests: run a body in a forked child traced
// with ptrace (all its threads: PTRACE_O_TRACECLONE) and SIGKILL it on entry to its k-th
// filesystem-changing syscall (write/pwrite/rename/unlink/mkdir/link/symlink/fsync/truncate/open…),
// so that call and everything after it never happens. A seccomp filter stops the child only at
// those calls (SECCOMP_RET_TRACE): a kill at any other syscall leaves the same bytes on disk as a
// kill at the next changing one, so k = 1, 2, … N (N = the count of a run to completion) visits
// every on-disk state a SIGKILL at any syscall can leave, at one stop per changing call instead of
// two per syscall. Linux x86-64/aarch64 only; the child dies with its tracer (PTRACE_O_EXITKILL).
#include <linux/audit.h>
#include <linux/filter.h>
#include <linux/seccomp.h>
#include <signal.h>
#include <stddef.h>
#include <sys/prctl.h>
#include <sys/ptrace.h>
#include <sys/syscall.h>
#include <sys/wait.h>
#include <fcntl.h>
#include <unistd.h>

#include <cstddef>
#include <exception>
#include <functional>
#include <map>
#include <vector>

namespace failbank::test {

namespace detail {
/// Install a seccomp filter that asks the tracer (SECCOMP_RET_TRACE) at every syscall that can
/// change files or directories, and allows everything else.
inline bool trace_changing_syscalls() {
  static const int kCalls[] = {
      SYS_write, SYS_pwrite64, SYS_writev, SYS_pwritev, SYS_pwritev2, SYS_renameat, SYS_renameat2, SYS_unlinkat,
      SYS_mkdirat, SYS_linkat, SYS_symlinkat, SYS_fsync, SYS_fdatasync, SYS_ftruncate, SYS_truncate,
      SYS_fallocate, SYS_copy_file_range, SYS_sendfile, SYS_fchmod, SYS_fchmodat, SYS_utimensat, SYS_sync_file_range,
#ifdef SYS_rename
      SYS_rename, SYS_unlink, SYS_rmdir, SYS_mkdir, SYS_link, SYS_symlink, SYS_creat, SYS_chmod,
#endif
  };
  constexpr std::size_t n = sizeof(kCalls) / sizeof(kCalls[0]);
  // openat(dirfd, path, flags, …) is traced only when it can create or change a file; the flags
  // are the low word of args[2] (little-endian).
  constexpr __u32 kWriting = O_WRONLY | O_RDWR | O_CREAT | O_TRUNC | O_APPEND;
  std::vector<sock_filter> prog;
  prog.push_back(BPF_STMT(BPF_LD | BPF_W | BPF_ABS, offsetof(seccomp_data, nr)));
  // [1] nr == openat ? fall through to the flags test : skip it (3 instructions)
  prog.push_back(BPF_JUMP(BPF_JMP | BPF_JEQ | BPF_K, static_cast<__u32>(SYS_openat), 0, 3));
  prog.push_back(BPF_STMT(BPF_LD | BPF_W | BPF_ABS, offsetof(seccomp_data, args) + 2 * sizeof(__u64)));
  prog.push_back(BPF_JUMP(BPF_JMP | BPF_JSET | BPF_K, kWriting, 0, 1));
  prog.push_back(BPF_STMT(BPF_RET | BPF_K, SECCOMP_RET_TRACE));
  // [5] (openat without writing flags jumps here too: nr is reloaded; it matches nothing below)
  prog.push_back(BPF_STMT(BPF_LD | BPF_W | BPF_ABS, offsetof(seccomp_data, nr)));
  for (std::size_t i = 0; i < n; ++i)
    prog.push_back(BPF_JUMP(BPF_JMP | BPF_JEQ | BPF_K, static_cast<__u32>(kCalls[i]), static_cast<__u8>(n - i), 0));
  prog.push_back(BPF_STMT(BPF_RET | BPF_K, SECCOMP_RET_ALLOW));
  prog.push_back(BPF_STMT(BPF_RET | BPF_K, SECCOMP_RET_TRACE));
  sock_fprog fprog{static_cast<unsigned short>(prog.size()), prog.data()};
  if (::prctl(PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) != 0) return false;
  return ::prctl(PR_SET_SECCOMP, SECCOMP_MODE_FILTER, &fprog) == 0;
}
}  // namespace detail

struct TracedRun {
  std::size_t syscalls = 0;  ///< file-changing syscalls reached (up to and including the fatal one)
  bool killed = false;       ///< true: SIGKILLed at entry `kill_at`; false: ran to its end
  int exit_code = -1;        ///< when not killed
};

/// Run `body` in a traced child; kill it on entry to its `kill_at`-th file-changing syscall
/// (1-based; 0 = never). The body's exceptions become exit code 2; a child that could not
/// install its filter exits with 3.
inline TracedRun run_traced(const std::function<void()>& body, std::size_t kill_at) {
  TracedRun out;
  const pid_t pid = ::fork();
  if (pid < 0) return out;
  if (pid == 0) {
    ::ptrace(PTRACE_TRACEME, 0, nullptr, nullptr);
    ::raise(SIGSTOP);
    if (!detail::trace_changing_syscalls()) ::_exit(3);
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
           reinterpret_cast<void*>(static_cast<long>(PTRACE_O_TRACESECCOMP | PTRACE_O_TRACECLONE | PTRACE_O_TRACEEXEC | PTRACE_O_EXITKILL)));
  ::ptrace(PTRACE_CONT, pid, nullptr, nullptr);
  std::map<pid_t, bool> seen;  // threads whose first stop has been handled
  bool killing = false;
  for (;;) {
    const pid_t w = ::waitpid(-1, &st, __WALL);
    if (w < 0) break;
    if (WIFEXITED(st) || WIFSIGNALED(st)) {
      if (w == pid) {
        if (WIFEXITED(st) && !killing) out.exit_code = WEXITSTATUS(st);
        break;
      }
      continue;
    }
    if (!WIFSTOPPED(st)) continue;
    const int sig = WSTOPSIG(st);
    long deliver = 0;
    const int event = st >> 16;
    if (sig == SIGTRAP && event == PTRACE_EVENT_SECCOMP) {
      if (!killing) {
        ++out.syscalls;
        if (kill_at != 0 && out.syscalls == kill_at) {
          ::kill(pid, SIGKILL);  // the thread is stopped before the call: it never runs
          killing = true;
          out.killed = true;
          continue;
        }
      }
    } else if (sig == SIGTRAP && event != 0) {
      // PTRACE_EVENT_CLONE / _EXEC (a body may exec a program): resume without a signal.
    } else if (sig == SIGSTOP && !seen.count(w)) {
      // A new thread's first stop (auto-attached by PTRACE_O_TRACECLONE).
    } else {
      deliver = sig;
    }
    seen[w] = true;
    if (!killing) ::ptrace(PTRACE_CONT, w, nullptr, reinterpret_cast<void*>(deliver));
  }
  return out;
}

}  // namespace failbank::test
