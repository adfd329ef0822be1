#pragma once
// The paired arena evaluation (loop/arena_eval.hpp) with served openpi policies: π₀ on one
// server, the candidate (e.g. the LoRA fine-tuned checkpoint) on another, every episode its own
// serve::OpenpiSource and connection. Pass `openpi_sources(servers)` to loop::run_evaluation:
//
//   loop::OpenpiEvalServers servers;
//   servers.base.port = 8000;       // π₀
//   servers.candidate.port = 8001;  // the candidate; the same server as base makes the FailBank arms run π₀
//   auto run = loop::run_evaluation(plan, loop::openpi_sources(servers), {"<π₀ sha256>", "openpi:pi05", "openpi:pi05_lora"});
//
// The shield arms (shield, teacher, failbank_shield) put the shield in the loop on the served
// policy's actions exactly as on an in-process one. A served policy draws its own noise, so the
// arms of one (offset, condition) share the env's seed and reset but not the policy's noise.
// Needs failbank::openpi and failbank::arena.
#include <string>
#include <utility>

#include "failbank/envs/arena/loop/arena_eval.hpp"
#include "failbank/envs/arena/openpi.hpp"
#include "failbank/serve/openpi_source.hpp"

namespace failbank::loop {

/// Replan every 5 actions, as openpi's LIBERO client (replan_steps = 5).
inline serve::OpenpiSourceOptions libero_source_options() {
  serve::OpenpiSourceOptions o;
  o.replan_every = 5;
  return o;
}

template <class MapObservation = arena::OpenpiObservationMap>
struct OpenpiEvalServers {
  serve::OpenpiClientOptions base;       ///< the server of π₀ (base, shield and teacher arms)
  serve::OpenpiClientOptions candidate;  ///< the server of the candidate (failbank and failbank_shield arms)
  serve::OpenpiSourceOptions source = libero_source_options();  ///< the label is prefixed to each episode's
  MapObservation map{};
};

/// The episode label in a served source's error messages: "L1-T2:shield o3 c0".
inline std::string eval_episode_label(const EvalEpisodeKey& key) {
  return task_label(key.level, key.task) + ":" + arm_name(key.arm) + " o" + std::to_string(key.offset) + " c" +
         std::to_string(key.condition);
}

/// `make_source` for run_evaluation: each episode connects to its arm's server.
template <class MapObservation>
auto openpi_sources(OpenpiEvalServers<MapObservation> servers) {
  return [servers = std::move(servers)](const EvalEpisodeKey& key) {
    serve::OpenpiSourceOptions o = servers.source;
    o.label = (o.label.empty() ? std::string() : o.label + " ") + eval_episode_label(key);
    return serve::OpenpiSource<MapObservation>(uses_adapter(key.arm) ? servers.candidate : servers.base, servers.map, o);
  };
}

}  // namespace failbank::loop
