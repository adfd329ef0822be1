// 01: the observe-only CBF teacher of Stage 1. The policy's nominal action heads straight into
// an obstacle; the teacher says what it would do instead (ã_t) and whether that counts as a
// correction (z_t). Nothing is executed here: in observe-only collection the env runs the nominal.
#include <failbank/shield/teacher.hpp>  // what it uses: a third of the umbrella header's compile time

#include <cstdio>

#include "cli.hpp"

namespace cli = failbank::examples::cli;

int main(int argc, char** argv) {
  using namespace failbank;
  cli::App app{"01: one observe-only CBF teacher proposal for a nominal action heading into two obstacles "
               "(exit 0 iff the teacher triggers)"};
  FAILBANK_CLI_PARSE(app, argc, argv);
  shield::PaperCbfTeacher teacher;  // ellipsoid barrier (paper) + exact joint QP
  shield::TeacherContext ctx;
  ctx.eef_position = Vec3(0.35, 0.00, 0.20);  // m
  ctx.obstacles.push_back({"wine_bottle_1", shield::Ellipsoid::sphere(Vec3(0.48, 0.0, 0.20), 0.04)});
  ctx.obstacles.push_back({"mug_1", {Vec3(0.40, 0.09, 0.18), Vec3(0.05, 0.05, 0.06), Mat3::Identity()}});
  teacher.reset(ctx);

  Action nominal = Action::Zero();
  nominal << 1.0, 0.6, 0.0, 0.0, 0.0, 0.0, -1.0;  // full step towards the bottle and the mug
  const shield::TeacherProposal p = teacher.propose(ctx, nominal);

  std::printf("nominal  dx dy dz = % .3f % .3f % .3f\n", nominal[0], nominal[1], nominal[2]);
  std::printf("proposal dx dy dz = % .3f % .3f % .3f\n", p.action[0], p.action[1], p.action[2]);
  std::printf("triggered z_t = %d, correction norm = %.3f, status = %s, active = %d\n", p.triggered ? 1 : 0,
              p.norm, std::string(shield::to_string(p.projection->status)).c_str(),
              p.projection->active_constraints);
  return p.triggered ? 0 : 1;
}
