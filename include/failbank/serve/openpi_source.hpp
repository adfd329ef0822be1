#pragma once
// A served openpi policy as a collect::NominalSource: the user's observation mapping turns the
// env's observation into the server's dict (images uint8 HWC, state float, prompt str), the
// server returns an H×7 `actions` chunk (any float/int dtype, honoured), and the source replans
// every k actions the way openpi's LIBERO client does (replan_steps): calls between requests
// return the rest of the last chunk, so row 0 is always the action to execute now.
// Any fault (connection lost, timeout, error frame, malformed reply, wrong shape or dtype,
// non-finite actions) throws openpi_error naming the server, the source's label and the step; the
// collect runner then unwinds the episode, so no half episode is committed.
#include <cmath>
#include <cstdint>
#include <memory>
#include <string>
#include <utility>

#include "failbank/core/rng.hpp"
#include "failbank/core/types.hpp"
#include "failbank/serve/openpi_client.hpp"

namespace failbank::serve {

struct OpenpiSourceOptions {
  int replan_every = 1;              ///< k: request a new chunk every k actions (openpi LIBERO: 5); 0 = use the whole chunk
  std::string actions_key = "actions";
  std::int64_t horizon = 0;          ///< required chunk rows H (0: any H >= 1)
  bool truncate_columns = false;     ///< accept H×D with D > 7 and keep the first 7 (padded outputs)
  std::string label;                 ///< goes into error messages (e.g. the cell name)
};

/// The chunk in a result: `actions` as H×7 doubles. Throws openpi_error naming `where`.
inline ActionChunk actions_chunk(const Decoded& reply, const OpenpiSourceOptions& opt, const std::string& where) {
  const auto it = reply.arrays.find(opt.actions_key);
  if (it == reply.arrays.end())
    throw openpi_error(ErrorSite{"", where, opt.actions_key}, "the reply has no '" + opt.actions_key + "' ndarray");
  const NdArray& a = it->second;
  const Dtype d = parse_dtype(a.dtype, where);
  if (d.kind == DtypeKind::boolean)
    throw openpi_error(ErrorSite{"", where, opt.actions_key}, "actions have dtype " + a.dtype + ", expected a numeric dtype");
  auto shape_str = [&] {
    std::string s = "(";
    for (std::size_t i = 0; i < a.shape.size(); ++i) s += (i ? ", " : "") + std::to_string(a.shape[i]);
    return s + ")";
  };
  if (a.shape.size() != 2 || a.shape[0] < 1 || a.shape[1] < kActionDim || (a.shape[1] != kActionDim && !opt.truncate_columns) ||
      (opt.horizon > 0 && a.shape[0] != opt.horizon))
    throw openpi_error(ErrorSite{"", where, opt.actions_key},
                       "actions have shape " + shape_str() + ", expected (" + (opt.horizon > 0 ? std::to_string(opt.horizon) : "H") + ", " +
                           std::to_string(kActionDim) + ")");
  const std::vector<double> v = a.to_doubles(where);
  const Eigen::Index rows = static_cast<Eigen::Index>(a.shape[0]);
  const Eigen::Index cols = static_cast<Eigen::Index>(a.shape[1]);
  ActionChunk c(rows, kActionDim);
  for (Eigen::Index h = 0; h < rows; ++h)
    for (Eigen::Index j = 0; j < kActionDim; ++j) {
      const double x = v[static_cast<std::size_t>(h * cols + j)];
      if (!std::isfinite(x))
        throw openpi_error(ErrorSite{"", where, opt.actions_key},
                           "non-finite action at row " + std::to_string(h) + ", column " + std::to_string(j));
      c(h, j) = x;
    }
  return c;
}

/// `MapObservation(const Observation&) -> ObsDict`.
template <class MapObservation>
class OpenpiSource {
 public:
  /// Connects now (so a dead server fails the cell before the env runs).
  OpenpiSource(OpenpiClientOptions client, MapObservation map, OpenpiSourceOptions options = {})
      : client_(std::make_unique<OpenpiClient>(std::move(client))), map_(std::move(map)), options_(std::move(options)) {
    if (options_.replan_every < 0) throw invalid_argument(ErrorSite{"", options_.label, "replan_every"}, "replan_every must be >= 0");
  }

  /// A new episode: the next chunk() requests a fresh chunk.
  void reset(Rng&) {
    plan_.resize(0, kActionDim);
    used_ = 0;
    step_ = 0;
  }

  /// The remaining actions of the current plan, row 0 first. The Rng is unused: the server's
  /// policy draws its own noise (its seed is the server's business).
  template <class Observation>
  ActionChunk chunk(const Observation& obs, Rng&) {
    const std::string where = context();
    const bool need = plan_.rows() == 0 || used_ >= plan_.rows() || (options_.replan_every > 0 && used_ >= options_.replan_every);
    if (need) {
      const Decoded reply = client_->infer(map_(obs), where);
      try {
        plan_ = actions_chunk(reply, options_, where);
      } catch (const openpi_error& e) {
        throw openpi_error(client_->url() + ": " + e.what());
      }
      used_ = 0;
      ++requests_;
    }
    ActionChunk out = plan_.bottomRows(plan_.rows() - used_);
    ++used_;
    ++step_;
    return out;
  }

  OpenpiClient& client() noexcept { return *client_; }
  long requests() const noexcept { return requests_; }

 private:
  std::string context() const {
    return (options_.label.empty() ? std::string() : options_.label + " ") + "step " + std::to_string(step_) + " (request " +
           std::to_string(requests_ + 1) + ")";
  }

  std::unique_ptr<OpenpiClient> client_;
  MapObservation map_;
  OpenpiSourceOptions options_;
  ActionChunk plan_ = ActionChunk(0, kActionDim);
  Eigen::Index used_ = 0;
  long step_ = 0;
  long requests_ = 0;
};

}  // namespace failbank::serve
