// An episode directory's COMPLETE marker and episode.json manifest through the fail-closed store
// reader (records::StoreReader::load and load_view) and the manifest schema parser
// (records::parse_episode_raw). The first input byte picks the file:
//   even: the rest is COMPLETE; episode.json and raw_steps.jsonl stay those of a valid episode;
//   odd:  the rest is episode.json, and COMPLETE is rewritten with its true sha256 and size, so
//         the input reaches the manifest parser instead of stopping at the checksum.
// Contract: the reader never throws and returns exactly one of episode / refusal; the unmodified
// files load; parse_episode_raw refuses only with failbank errors.
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <string>

#include "failbank/records/episode_store.hpp"
#include "failbank/records/file_io.hpp"
#include "failbank/records/schema.hpp"
#include "failbank/records/sha256.hpp"
#include "failbank/records/synthetic.hpp"
#include "fuzz_common.hpp"

using namespace failbank;
using namespace failbank::records;
namespace fs = std::filesystem;

namespace {
struct Fixture {
  fs::path root, dir;
  std::string complete, manifest;
  Fixture() {
    const char* t = std::getenv("TMPDIR");
    root = fs::path(t ? t : "/tmp") / ("failbank_fuzz_episode_" + std::to_string(::getpid()));
    fs::remove_all(root);
    synthetic::StoreSpec spec;
    spec.episodes = 1;
    spec.steps_per_episode = 3;
    spec.distinct_blobs_per_episode = 1;
    spec.image_side = 2;
    spec.chunk_horizon = 2;
    synthetic::write_store(root, spec);
    StoreReader reader(root);
    dir = reader.episode_dirs().at(0);
    complete = records::detail::read_file(dir / kCompleteFile);
    manifest = records::detail::read_file(dir / kEpisodeManifestFile);
  }
  ~Fixture() {
    std::error_code ec;
    fs::remove_all(root, ec);
  }
};
void put(const fs::path& p, std::string_view bytes) {
  std::ofstream out(p, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const unsigned char* data, std::size_t size) {
  static Fixture fx;
  const bool manifest_mode = size > 0 && (data[0] & 1) != 0;
  const std::string_view body = size > 0 ? fuzz::as_text(data + 1, size - 1) : std::string_view{};
  if (manifest_mode) {
    Json complete = Json::parse(fx.complete);
    complete[kChecksumsKey][kEpisodeManifestFile] = Json{{keys::sha256, sha256_hex(body)},
                                                         {kSizeBytesKey, static_cast<std::int64_t>(body.size())}};
    put(fx.dir / kEpisodeManifestFile, body);
    put(fx.dir / kCompleteFile, complete.dump());
    const Json j = Json::parse(body, nullptr, /*allow_exceptions=*/false);
    if (!j.is_discarded())
      fuzz::refuses_only_with_failbank_errors([&] { (void)parse_episode_raw(j, ErrorSite{"fuzz/episode.json", "", ""}); });
  } else {
    put(fx.dir / kEpisodeManifestFile, fx.manifest);
    put(fx.dir / kCompleteFile, body);
  }
  StoreReader reader(fx.root);
  EpisodeLoad load;
  FUZZ_REQUIRE(fuzz::refuses_only_with_failbank_errors([&] { load = reader.load(fx.dir); }));
  FUZZ_REQUIRE(load.episode.has_value() != load.refusal.has_value());
  ViewScratch vs;
  std::optional<Refusal> view_refusal;
  FUZZ_REQUIRE(fuzz::refuses_only_with_failbank_errors([&] { view_refusal = reader.load_view(fx.dir, vs); }));
  FUZZ_REQUIRE(view_refusal.has_value() == load.refusal.has_value());
  if (manifest_mode ? body == fx.manifest : body == fx.complete) FUZZ_REQUIRE(load.episode.has_value());
  return 0;
}
