// records::BlobStore::ok (admit's bulk blob check) against BlobStore::check: for good blobs, a
// missing one, one with a flipped byte, a truncated one, references with the wrong nbytes, a
// malformed digest or a path that is not the digest's, by directory descriptor and by path, with
// one buffer reused across blobs of different sizes, ok(ref) is check(ref).empty().
#include <catch2/catch.hpp>

#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "failbank/records/blob_store.hpp"
#include "test_support.hpp"

namespace frec = failbank::records;
namespace bfs = std::filesystem;

TEST_CASE("BlobStore::ok agrees with check() on good and damaged blobs", "[records][blob]") {
  const bfs::path root = failbank::test::fresh_dir("records-blob-ok");
  frec::BlobStore store(root / "blobs", frec::BlobStoreOptions{false});
  std::vector<frec::BlobRef> refs;
  for (int k = 0; k < 6; ++k) {
    frec::NpyArray a;
    a.dtype = "|u1";
    const std::int64_t n = k == 5 ? 200000 : 3 + 40 * k;  // one larger than the first read
    a.shape = {n};
    a.data.assign(static_cast<std::size_t>(n), static_cast<char>('a' + k));
    refs.push_back(store.put(a));
  }
  // Damage: blob 1 removed, blob 2 one byte flipped, blob 3 cut short.
  bfs::remove(root / "blobs" / refs[1].path);
  {
    const bfs::path p = root / "blobs" / refs[2].path;
    std::string bytes = frec::detail::read_file(p);
    bytes.back() = static_cast<char>(bytes.back() ^ 1);
    std::ofstream(p, std::ios::binary | std::ios::trunc) << bytes;
  }
  REQUIRE(::truncate((root / "blobs" / refs[3].path).c_str(), 20) == 0);
  std::vector<frec::BlobRef> cases = refs;
  frec::BlobRef wrong_nbytes = refs[0];
  wrong_nbytes.nbytes += 1;
  cases.push_back(wrong_nbytes);
  frec::BlobRef malformed = refs[4];
  malformed.sha256[0] = 'G';
  cases.push_back(malformed);
  frec::BlobRef other_path = refs[4];
  other_path.path = refs[0].path;
  cases.push_back(other_path);
  frec::BlobRef escaped = refs[4];
  escaped.path = "../" + escaped.path;
  cases.push_back(escaped);

  const int dir_fd = store.open_dir();
  REQUIRE(dir_fd >= 0);
  frec::detail::ByteBuffer buf;
  std::size_t good = 0;
  for (int round = 0; round < 2; ++round)  // the buffer keeps the large blob's bytes in between
    for (std::size_t i = 0; i < cases.size(); ++i) {
      INFO("case " << i);
      const bool want = store.check(cases[i]).empty();
      CHECK(store.ok(cases[i], dir_fd, buf) == want);
      CHECK(store.ok(cases[i], -1, buf) == want);
      good += want;
    }
  ::close(dir_fd);
  CHECK(good == 2 * 3);  // blobs 0, 4 and 5
}
