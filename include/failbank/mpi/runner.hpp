#pragma once
// Collection and evaluation across MPI ranks into one store (the optional failbank::mpi component;
// Open MPI from Debian: libopenmpi-dev, openmpi-bin).
//
//   mpi::run_cells   collective over a communicator: the same contract as collect::run_cells (a
//                    cell function, runner options, provenance; a RunSummary in cell order, the
//                    same on every rank), with the cells handed out one at a time. Rank 0's main
//                    thread hands out cells while a second thread of rank 0 runs cells too, so
//                    every rank computes, and a rank that finishes early asks for the next cell: a
//                    slow cell does not stall the others, a failed one is recorded as "fail" and
//                    the run goes on. Each rank writes its episodes into the shared store and its
//                    result files into the shared results folder itself.
//   mpi::Pool        for a driver whose stages run on rank 0 only (the loop: derive, admit, merge,
//                    update and guard on rank 0) while collection and evaluation use every rank:
//                    rank 0 calls pool.run(job, cells, …), the other ranks sit in
//                    pool.serve(factory) and build the cell function for each job from its JSON.
// Resuming: with options.results_dir set, cells with a passing result file are skipped and a
// COMPLETE episode of a cell whose process died before writing its result is adopted
// (collect::adopt_committed), so rerunning the same command runs only the missing cells and
// nothing is duplicated. A rank that dies takes the job down (MPI's default error handler); its
// unfinished cell has no COMPLETE episode (the store's writers never publish half an episode).
// Threading: MPI_THREAD_FUNNELED is enough, only the main thread of each rank calls MPI. No wait
// spins (detail::wait): a rank waiting for work sleeps instead of busy-polling a core.
#include <mpi.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <exception>
#include <filesystem>
#include <functional>
#include <mutex>
#include <ostream>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/collect/resume.hpp"
#include "failbank/collect/runner.hpp"
#include "failbank/collect/slice.hpp"
#include "failbank/core/error.hpp"
#include "failbank/records/file_io.hpp"

namespace failbank::mpi {

/// MPI_Init_thread / MPI_Finalize for a program (if MPI is not initialised yet).
class Environment {
 public:
  Environment(int& argc, char**& argv) {
    int initialised = 0;
    MPI_Initialized(&initialised);
    if (!initialised) {
      int provided = 0;
      MPI_Init_thread(&argc, &argv, MPI_THREAD_FUNNELED, &provided);
      owns_ = true;
      if (provided < MPI_THREAD_FUNNELED)
        throw io_error(ErrorSite{"", "", "MPI"}, "the MPI library does not provide MPI_THREAD_FUNNELED");
    }
  }
  Environment(const Environment&) = delete;
  Environment& operator=(const Environment&) = delete;
  ~Environment() {
    int finalised = 0;
    MPI_Finalized(&finalised);
    if (owns_ && !finalised) MPI_Finalize();
  }
  static int rank(MPI_Comm comm = MPI_COMM_WORLD) {
    int r = 0;
    MPI_Comm_rank(comm, &r);
    return r;
  }
  static int size(MPI_Comm comm = MPI_COMM_WORLD) {
    int s = 1;
    MPI_Comm_size(comm, &s);
    return s;
  }

 private:
  bool owns_ = false;
};

namespace detail {
inline constexpr int kTagRequest = 7101;  ///< worker -> rank 0: "my last result; give me a cell"
inline constexpr int kTagAssign = 7102;   ///< rank 0 -> worker: a cell index, or -1 when done

/// Wait for a request without spinning. Open MPI's blocking calls busy-poll a core; on a machine
/// with as many ranks as cores that steals the core a computing rank (or rank 0's own worker
/// thread, or rank 0's update while the others wait for the next job) needs. So every wait here
/// tests and sleeps, backing off from 20 µs to 1 ms: a latency far below an episode's.
inline void wait(MPI_Request& req) {
  auto pause = std::chrono::microseconds(20);
  for (;;) {
    int done = 0;
    MPI_Test(&req, &done, MPI_STATUS_IGNORE);
    if (done) return;
    std::this_thread::sleep_for(pause);
    pause = std::min(pause * 2, std::chrono::microseconds(1000));
  }
}

inline void send_string(const std::string& s, int dest, int tag, MPI_Comm comm) {
  MPI_Request req;
  MPI_Isend(s.data(), static_cast<int>(s.size()), MPI_CHAR, dest, tag, comm, &req);
  wait(req);
}
inline void send_index(long long k, int dest, int tag, MPI_Comm comm) {
  MPI_Request req;
  MPI_Isend(&k, 1, MPI_LONG_LONG, dest, tag, comm, &req);
  wait(req);
}
inline long long recv_index(int source, int tag, MPI_Comm comm) {
  long long k = -1;
  MPI_Request req;
  MPI_Irecv(&k, 1, MPI_LONG_LONG, source, tag, comm, &req);
  wait(req);
  return k;
}
/// The next message with `tag` from anyone (polls with MPI_Iprobe and sleeps, see wait()).
inline std::string recv_string(int source, int tag, MPI_Comm comm, MPI_Status* status_out = nullptr) {
  MPI_Status st;
  auto pause = std::chrono::microseconds(20);
  for (;;) {
    int flag = 0;
    MPI_Iprobe(source, tag, comm, &flag, &st);
    if (flag) break;
    std::this_thread::sleep_for(pause);
    pause = std::min(pause * 2, std::chrono::microseconds(1000));
  }
  int n = 0;
  MPI_Get_count(&st, MPI_CHAR, &n);
  std::string s(static_cast<std::size_t>(n), '\0');
  MPI_Recv(s.data(), n, MPI_CHAR, st.MPI_SOURCE, tag, comm, MPI_STATUS_IGNORE);
  if (status_out) *status_out = st;
  return s;
}
inline std::string bcast_string(std::string s, int root, MPI_Comm comm) {
  long long n = static_cast<long long>(s.size());
  MPI_Request req;
  MPI_Ibcast(&n, 1, MPI_LONG_LONG, root, comm, &req);
  wait(req);
  s.resize(static_cast<std::size_t>(n));
  MPI_Ibcast(s.data(), static_cast<int>(n), MPI_CHAR, root, comm, &req);
  wait(req);
  return s;
}

inline nlohmann::json to_json(const collect::Cell& c) {
  return {{"task", c.task}, {"level", c.level}, {"offset", c.offset}, {"condition", c.condition}, {"seed", c.seed}};
}
inline collect::Cell cell_from_json(const nlohmann::json& j) {
  return {j.at("task").get<int>(), j.at("level").get<int>(), j.at("offset").get<int>(),
          j.at("condition").get<std::string>(), j.at("seed").get<std::uint64_t>()};
}
inline nlohmann::json to_json(const collect::CellResult& r) {
  return {{"cell", to_json(r.cell)}, {"ok", r.ok}, {"error", r.error}, {"success", r.success}, {"cost", r.cost},
          {"first_step_cost", r.first_step_cost}, {"steps", r.steps}, {"triggers", r.triggers},
          {"episode_id", r.episode_id}, {"episode_dir", r.episode_dir.string()}, {"result_file", r.result_file.string()}};
}
inline collect::CellResult result_from_json(const nlohmann::json& j) {
  collect::CellResult r;
  r.cell = cell_from_json(j.at("cell"));
  r.ok = j.at("ok").get<bool>();
  r.error = j.at("error").get<std::string>();
  r.success = j.at("success").get<bool>();
  r.cost = j.at("cost").get<double>();
  r.first_step_cost = j.at("first_step_cost").get<double>();
  r.steps = j.at("steps").get<int>();
  r.triggers = j.at("triggers").get<int>();
  r.episode_id = j.at("episode_id").get<std::string>();
  r.episode_dir = j.at("episode_dir").get<std::string>();
  r.result_file = j.at("result_file").get<std::string>();
  return r;
}
inline nlohmann::json to_json(const collect::RunSummary& s) {
  nlohmann::json rs = nlohmann::json::array();
  for (const auto& r : s.results) rs.push_back(to_json(r));
  return {{"results", rs}, {"wall_seconds", s.wall_seconds}, {"total_steps", s.total_steps}, {"failed", s.failed}};
}
inline collect::RunSummary summary_from_json(const nlohmann::json& j) {
  collect::RunSummary s;
  for (const auto& r : j.at("results")) s.results.push_back(result_from_json(r));
  s.wall_seconds = j.at("wall_seconds").get<double>();
  s.total_steps = j.at("total_steps").get<long>();
  s.failed = j.at("failed").get<int>();
  return s;
}

/// One cell, exceptions turned into a "fail" result, the result file written (shared folder).
template <class RunCell>
collect::CellResult run_one(const collect::Cell& cell, RunCell& run_cell, std::size_t worker,
                            const collect::RunnerOptions& options, const collect::Provenance& provenance) {
  collect::CellResult r;
  try {
    r = run_cell(cell, worker);
    r.cell = cell;
  } catch (const std::exception& e) {
    r = collect::CellResult{};
    r.cell = cell;
    r.ok = false;
    r.error = e.what();
  }
  if (!options.results_dir.empty()) {
    r.result_file = options.results_dir / r.cell.name() / "result.json";
    records::detail::make_dirs(r.result_file.parent_path());
    records::detail::atomic_write_file(r.result_file, collect::result_json(r, provenance).dump(2) + "\n", options.durable);
  }
  return r;
}
}  // namespace detail

/// MPI_Barrier without spinning (the others may wait minutes, e.g. while rank 0 trains the base).
inline void barrier(MPI_Comm comm = MPI_COMM_WORLD) {
  MPI_Request req;
  MPI_Ibarrier(comm, &req);
  detail::wait(req);
}

/// The engine under run_cells and Pool::map (collective over `comm`): task k of [0, n) runs
/// fn(k) -> JSON text on whichever rank asks first; rank 0's main thread hands out tasks while
/// a second thread of rank 0 runs tasks too. `on_done(k, text)` is called on rank 0, one call at a
/// time, as results arrive (progress). Returns every task's text in task order on rank 0, an
/// empty vector on the other ranks. fn must not throw (wrap failures into its JSON).
template <class Fn, class OnDone>
std::vector<std::string> distribute(std::size_t n, Fn&& fn, OnDone&& on_done, MPI_Comm comm = MPI_COMM_WORLD) {
  const int rank = Environment::rank(comm), size = Environment::size(comm);
  if (rank != 0) {
    std::string last;
    for (;;) {
      detail::send_string(last, 0, detail::kTagRequest, comm);
      const long long k = detail::recv_index(0, detail::kTagAssign, comm);
      if (k < 0) return {};
      last = nlohmann::json{{"k", k}, {"r", fn(static_cast<std::size_t>(k))}}.dump();
    }
  }
  std::vector<std::string> out(n);
  std::atomic<std::size_t> next{0};
  std::mutex mu;
  auto record = [&](std::size_t k, std::string&& text) {
    std::lock_guard<std::mutex> lock(mu);
    on_done(k, text);
    out[k] = std::move(text);
  };
  std::thread local([&] {  // never calls MPI: MPI_THREAD_FUNNELED holds
    for (std::size_t k = next++; k < n; k = next++) record(k, fn(k));
  });
  int active = size - 1;
  while (active > 0) {
    MPI_Status st;
    const std::string msg = detail::recv_string(MPI_ANY_SOURCE, detail::kTagRequest, comm, &st);
    if (!msg.empty()) {
      auto j = nlohmann::json::parse(msg);
      record(j.at("k").get<std::size_t>(), j.at("r").get<std::string>());
    }
    const std::size_t k = next++;
    long long assign = k < n ? static_cast<long long>(k) : -1;
    if (assign < 0) --active;
    detail::send_index(assign, st.MPI_SOURCE, detail::kTagAssign, comm);
  }
  local.join();
  return out;
}

/// Run `cells` over every rank of `comm` (collective: every rank calls it with the same cells and
/// options). `run_cell(cell, worker)` is called on the rank that takes the cell, with worker = its
/// rank. Returns the same summary on every rank: the results of all `cells` in cell order (with
/// options.results_dir set, read back from the result files, so cells done by an earlier run are
/// included). options.threads is ignored: one cell at a time per rank (use more ranks).
/// `store_root`, when given with a results folder, lets a rerun adopt committed episodes.
template <class RunCell>
collect::RunSummary run_cells(const std::vector<collect::Cell>& cells, RunCell&& run_cell,
                              const collect::RunnerOptions& options, collect::Provenance provenance,
                              MPI_Comm comm = MPI_COMM_WORLD, const std::filesystem::path& store_root = {}) {
  const int rank = Environment::rank(comm), size = Environment::size(comm);
  if (provenance.host.empty()) provenance.host = collect::host_name();
  const auto t0 = std::chrono::steady_clock::now();
  auto elapsed = [&] { return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(); };

  // Rank 0 decides what is still to do (resume) and tells everyone.
  std::string todo_text;
  if (rank == 0) {
    try {
      if (!options.results_dir.empty() && !store_root.empty())
        collect::adopt_committed(cells, store_root, options.results_dir, options.durable);
      nlohmann::json t = nlohmann::json::array();
      for (std::size_t i = 0; i < cells.size(); ++i)
        if (options.results_dir.empty() || !collect::cell_done(cells[i], options.results_dir)) t.push_back(i);
      todo_text = t.dump();
    } catch (const std::exception& e) {
      todo_text = nlohmann::json{{"error", e.what()}}.dump();
    }
  }
  todo_text = detail::bcast_string(std::move(todo_text), 0, comm);
  std::vector<std::size_t> todo;
  {
    const auto t = nlohmann::json::parse(todo_text);
    if (t.is_object()) throw io_error(ErrorSite{options.results_dir.string(), "", "resume"}, t.at("error").get<std::string>());
    for (const auto& i : t) todo.push_back(i.get<std::size_t>());
  }

  std::size_t finished = 0;
  long steps = 0;
  int failed = 0;
  double last_print = -1e9;
  const auto texts = distribute(
      todo.size(),
      [&](std::size_t k) {
        return detail::to_json(detail::run_one(cells[todo[k]], run_cell, static_cast<std::size_t>(rank), options, provenance))
            .dump();
      },
      [&](std::size_t, const std::string& text) {
        const auto j = nlohmann::json::parse(text);
        steps += j.at("steps").get<long>();
        failed += j.at("ok").get<bool>() ? 0 : 1;
        ++finished;
        if (!options.progress) return;
        const double s = elapsed();
        if (finished == todo.size() || s - last_print >= options.progress_interval_s) {
          last_print = s;
          *options.progress << collect::progress_line(finished, todo.size(), failed, steps, s) << " | " << size
                            << " ranks\n"
                            << std::flush;
        }
      },
      comm);

  // Rank 0 assembles the summary (all cells, in cell order) and every rank returns it.
  std::string text;
  if (rank == 0) {
    collect::RunSummary s;
    if (!options.results_dir.empty()) {
      s = collect::gather_results(cells, options.results_dir);
    } else {
      for (const auto& t : texts) {
        s.results.push_back(detail::result_from_json(nlohmann::json::parse(t)));
        s.total_steps += s.results.back().steps;
        s.failed += s.results.back().ok ? 0 : 1;
      }
    }
    s.wall_seconds = elapsed();
    text = detail::to_json(s).dump();
  }
  return detail::summary_from_json(nlohmann::json::parse(detail::bcast_string(std::move(text), 0, comm)));
}

/// What a serving rank runs for one job (Pool::serve's factory returns it): `cell` for a job
/// started with Pool::run (cells), `task` for one started with Pool::map (index -> JSON text).
struct Work {
  std::function<collect::CellResult(const collect::Cell&, std::size_t)> cell;
  std::function<std::string(std::size_t)> task;
};

/// Every rank computes while rank 0 drives (the loop: derive, admit, merge, update and guard on
/// rank 0, collection and evaluation on every rank). Rank 0 calls run(job, cells, …) or
/// map(job, n, fn) for each distributed step and stop() at the end; every other rank calls
/// serve(factory) once, where factory(job) returns the Work for that job, built from the job's
/// JSON alone (the round, the policy reference, the store folder…), so it must describe
/// everything the step depends on.
class Pool {
 public:
  explicit Pool(MPI_Comm comm = MPI_COMM_WORLD) : comm_(comm) {}
  bool is_root() const { return Environment::rank(comm_) == 0; }
  int size() const { return Environment::size(comm_); }
  MPI_Comm comm() const { return comm_; }

  /// Rank 0: run `cells` of `job` over every rank (mpi::run_cells).
  template <class RunCell>
  collect::RunSummary run(const nlohmann::json& job, const std::vector<collect::Cell>& cells, RunCell&& run_cell,
                          const collect::RunnerOptions& options, const collect::Provenance& provenance,
                          const std::filesystem::path& store_root = {}) {
    nlohmann::json cj = nlohmann::json::array();
    for (const auto& c : cells) cj.push_back(detail::to_json(c));
    const nlohmann::json msg = {{"kind", "cells"},
                                {"job", job},
                                {"cells", cj},
                                {"results_dir", options.results_dir.string()},
                                {"durable", options.durable},
                                {"store_root", store_root.string()},
                                {"provenance", collect::result_json(collect::CellResult{}, provenance).at("provenance")}};
    detail::bcast_string(msg.dump(), 0, comm_);
    return run_cells(cells, std::forward<RunCell>(run_cell), options, provenance, comm_, store_root);
  }

  /// Rank 0: tasks 0 … n−1 of `job` over every rank; fn(k) returns task k's JSON text (on rank 0
  /// this fn runs; on the others the factory's Work::task). Results in task order.
  template <class Fn, class OnDone>
  std::vector<std::string> map(const nlohmann::json& job, std::size_t n, Fn&& fn, OnDone&& on_done) {
    detail::bcast_string(nlohmann::json{{"kind", "map"}, {"job", job}, {"n", n}}.dump(), 0, comm_);
    return distribute(n, std::forward<Fn>(fn), std::forward<OnDone>(on_done), comm_);
  }

  /// Rank 0: release the serving ranks.
  void stop() { detail::bcast_string(nlohmann::json{{"kind", "stop"}}.dump(), 0, comm_); }

  /// Every rank but 0: serve jobs until stop().
  template <class Factory>
  void serve(Factory&& factory) {
    for (;;) {
      const auto msg = nlohmann::json::parse(detail::bcast_string({}, 0, comm_));
      const std::string kind = msg.at("kind").get<std::string>();
      if (kind == "stop") return;
      Work work = factory(msg.at("job"));
      if (kind == "map") {
        distribute(msg.at("n").get<std::size_t>(), work.task, [](std::size_t, const std::string&) {}, comm_);
        continue;
      }
      std::vector<collect::Cell> cells;
      for (const auto& c : msg.at("cells")) cells.push_back(detail::cell_from_json(c));
      collect::RunnerOptions options;
      options.results_dir = msg.at("results_dir").get<std::string>();
      options.durable = msg.at("durable").get<bool>();
      const auto& p = msg.at("provenance");
      collect::Provenance prov;
      prov.policy_checkpoint_sha256 = p.at("policy_checkpoint_sha256").get<std::string>();
      prov.policy_name = p.at("policy").get<std::string>();
      prov.teacher_config = p.at("teacher_config");
      prov.execute_mode = p.at("execute").get<std::string>();
      prov.task_suite = p.at("task_suite").get<std::string>();
      prov.failbank_version = p.at("failbank_version").get<std::string>();
      run_cells(cells, work.cell, options, prov, comm_, std::filesystem::path(msg.at("store_root").get<std::string>()));
    }
  }

 private:
  MPI_Comm comm_;
};

/// A collect::CellRunner that runs a stage's cells over every rank of `pool` (rank 0 side; the
/// serving ranks rebuild the cell function from the job in Pool::serve's factory).
inline collect::CellRunner cell_runner(Pool& pool) {
  return [&pool](const nlohmann::json& job, const std::vector<collect::Cell>& cells, const collect::CellFunction& run_cell,
                 const collect::RunnerOptions& options, const collect::Provenance& provenance) {
    return pool.run(job, cells, run_cell, options, provenance);
  };
}

/// A collect::TaskRunner over every rank of `pool`, with a progress line on `progress` at most
/// every `interval_s` seconds.
inline collect::TaskRunner task_runner(Pool& pool, std::ostream* progress = nullptr, double interval_s = 10.0) {
  return [&pool, progress, interval_s](const nlohmann::json& job, std::size_t n,
                                       const std::function<std::string(std::size_t)>& task) {
    const auto t0 = std::chrono::steady_clock::now();
    std::size_t finished = 0;
    double last = -1e9;
    return pool.map(job, n, task, [&](std::size_t, const std::string&) {
      ++finished;
      if (!progress) return;
      const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      if (finished == n || s - last >= interval_s) {
        last = s;
        *progress << job.value("stage", std::string("tasks")) << ": " << finished << "/" << n << " on " << pool.size()
                  << " ranks | " << static_cast<long>(s) << " s\n"
                  << std::flush;
      }
    });
  };
}

}  // namespace failbank::mpi
