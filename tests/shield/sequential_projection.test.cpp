#include <catch2/catch.hpp>

#include <array>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>
#include <string>

#include "failbank/core/rng.hpp"
#include "failbank/shield/sequential_projection.hpp"
#include "failbank/shield/sphere_barrier.hpp"
#include "failbank/shield/trigger.hpp"

using namespace failbank;
using namespace failbank::shield;

TEST_CASE("Sequential projection follows the release pass step by step", "[shield][sequential]") {
  const SequentialProjection seq;
  const CbfConfig cfg;
  // Two half-spaces: v_x ≥ −0.09 (h 0.03, +x), then v_y ≥ 0.15 (h −0.05, +y).
  std::array<BarrierValue, 2> values{BarrierValue{0.03, Vec3::UnitX()}, BarrierValue{-0.05, Vec3::UnitY()}};
  const ProjectionResult r = seq.project(Vec3(-2.0, -0.5, 0.3), values, cfg);
  REQUIRE(r.status == ProjectionStatus::projected);
  REQUIRE(r.active_constraints == 2);
  REQUIRE(r.translation.x() == Approx(-0.09));
  REQUIRE(r.translation.y() == Approx(0.15));
  REQUIRE(r.translation.z() == 0.3);
  REQUIRE(r.min_barrier.value() == -0.05);
  // Each step re-clips: a step that overshoots the box is clipped (not jointly guaranteed, §2.3).
  std::array<BarrierValue, 1> big{BarrierValue{-0.5, Vec3::UnitZ()}};  // v_z ≥ 1.5
  const ProjectionResult c = seq.project(Vec3::Zero(), big, cfg);
  REQUIRE(c.translation.z() == 1.0);
  REQUIRE(c.status == ProjectionStatus::projected);
  // Bad input and an empty obstacle list.
  REQUIRE(seq.project(Vec3(0, std::numeric_limits<double>::quiet_NaN(), 0), values, cfg).status ==
          ProjectionStatus::invalid_input);
  const ProjectionResult e = seq.project(Vec3(0.5, 3.0, 0.0), std::span<const BarrierValue>{}, cfg);
  REQUIRE(e.status == ProjectionStatus::nominal_safe);
  REQUIRE(e.translation == Vec3(0.5, 1.0, 0.0));
  REQUIRE_FALSE(e.min_barrier.has_value());
}

TEST_CASE("Trigger rule needs a projection and a correction above override_eps", "[shield][trigger]") {
  const Vec3 u(2.0, 0.0, 0.0);
  REQUIRE_FALSE(cbf_triggered(ProjectionStatus::nominal_safe, Vec3(1.0, 0.0, 0.0), u, 1e-6));  // clip only
  REQUIRE(cbf_triggered(ProjectionStatus::projected, Vec3(1.0, 0.0, 0.0), u, 1e-6));
  REQUIRE_FALSE(cbf_triggered(ProjectionStatus::projected, Vec3(1.0, 0.0, 0.0) + Vec3(1e-7, 0, 0), Vec3(1.0, 0, 0), 1e-6));
  REQUIRE(cbf_triggered(ProjectionStatus::projected, Vec3(1.0, 0.0, 0.0) + Vec3(2e-6, 0, 0), Vec3(1.0, 0, 0), 1e-6));
  REQUIRE(cbf_triggered(ProjectionStatus::infeasible, Vec3::Zero(), Vec3(0.5, 0, 0), 1e-6));
  REQUIRE_FALSE(cbf_triggered(ProjectionStatus::invalid_input, Vec3::Zero(), Vec3(0.5, 0, 0), 1e-6));
  REQUIRE(correction_norm(Vec3(1, 2, 2), Vec3::Zero()) == 3.0);
}

// The release's pass transcribed in numpy (reference-implementation.md §2.2–§2.3) must give the
// same bits as SphereDistanceBarrier + SequentialProjection on the same inputs.
TEST_CASE("Sequential projection is bit identical to a numpy transcription of the release", "[shield][sequential]") {
  const char* tmp_env = std::getenv("FAILBANK_TEST_TMP");
  const std::string dir = tmp_env ? std::string(tmp_env) : (std::filesystem::temp_directory_path() / "failbank_shield").string();
  REQUIRE(std::system(("mkdir -p '" + dir + "'").c_str()) == 0);
  const std::string in_path = dir + "/seq_release_in.txt", out_path = dir + "/seq_release_out.txt",
                    py_path = dir + "/seq_release.py";
  {
    std::ofstream py(py_path);
    py << R"PY(import sys
import numpy as np
alpha, mt, eef, rad, margin = 3.0, 1.0, 0.03, 0.04, 0.02
out = []
for line in open(sys.argv[1]):
    f = [float.fromhex(t) for t in line.split()]
    u = np.array(f[0:3]); x = np.array(f[3:6]); k = int(f[6])
    centres = [np.array(f[7 + 3 * j: 10 + 3 * j]) for j in range(k)]
    v = np.clip(np.asarray(u, dtype=float), -mt, mt)
    active = 0
    hs = []
    for c in centres:
        diff = x - c
        d = float(np.linalg.norm(diff))
        n = diff / d if d > 1e-12 else np.array([1.0, 0.0, 0.0])
        radii = np.array([rad, rad, rad]); R = np.eye(3)
        rho = float(np.linalg.norm(radii * (R.T @ n)))
        h = d - (eef + rho + margin)
        hs.append(h)
        lower = -alpha * h
        nv = float(np.dot(n, v))
        if nv < lower:
            v = np.clip(v + (lower - nv) * n, -mt, mt)
            active += 1
    out.append(" ".join([float(t).hex() for t in v] + [str(active), float(min(hs)).hex()]))
open(sys.argv[2], "w").write("\n".join(out) + "\n")
)PY";
  }
  Rng rng(99);
  struct Case {
    Vec3 u, x;
    std::vector<Vec3> centres;
  };
  std::vector<Case> cases;
  {
    std::ofstream in(in_path);
    char buf[64];
    auto hex = [&](double d) {
      std::snprintf(buf, sizeof buf, "%a", d);
      return std::string(buf);
    };
    for (int i = 0; i < 400; ++i) {
      Case c;
      c.u = Vec3(rng.uniform(-1.6, 1.6), rng.uniform(-1.6, 1.6), rng.uniform(-1.6, 1.6));
      c.x = Vec3(rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.7, 1.1));
      const int k = 1 + static_cast<int>(rng.uniform_index(5));
      for (int j = 0; j < k; ++j)
        c.centres.push_back(c.x + Vec3(rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2)));
      in << hex(c.u.x()) << ' ' << hex(c.u.y()) << ' ' << hex(c.u.z()) << ' ' << hex(c.x.x()) << ' ' << hex(c.x.y())
         << ' ' << hex(c.x.z()) << ' ' << hex(static_cast<double>(k));
      for (const Vec3& ce : c.centres) in << ' ' << hex(ce.x()) << ' ' << hex(ce.y()) << ' ' << hex(ce.z());
      in << '\n';
      cases.push_back(std::move(c));
    }
  }
  const std::string cmd = std::string(FAILBANK_PYTHON) + " '" + py_path + "' '" + in_path + "' '" + out_path + "'";
  REQUIRE(std::system(cmd.c_str()) == 0);
  std::ifstream out(out_path);
  const SequentialProjection seq;
  const CbfConfig cfg;
  int active_cases = 0;
  for (const Case& c : cases) {
    std::string line;
    REQUIRE(std::getline(out, line));
    std::istringstream ls(line);
    std::string v0, v1, v2, h;
    int active = -1;
    ls >> v0 >> v1 >> v2 >> active >> h;
    std::vector<BarrierValue> values;
    for (const Vec3& ce : c.centres) values.push_back(SphereDistanceBarrier::make(Ellipsoid::sphere(ce, 0.04), cfg).evaluate(c.x));
    const ProjectionResult r = seq.project(c.u, values, cfg);
    REQUIRE(r.translation.x() == std::strtod(v0.c_str(), nullptr));
    REQUIRE(r.translation.y() == std::strtod(v1.c_str(), nullptr));
    REQUIRE(r.translation.z() == std::strtod(v2.c_str(), nullptr));
    REQUIRE(r.active_constraints == active);
    REQUIRE(r.min_barrier.value() == std::strtod(h.c_str(), nullptr));
    active_cases += active > 0 ? 1 : 0;
  }
  REQUIRE(active_cases >= 100);
}
