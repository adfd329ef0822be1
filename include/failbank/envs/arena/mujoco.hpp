#pragma once
// Owning handles for MuJoCo 2.2's mjModel / mjData and the in-memory XML loader.
//
// MuJoCo 2.2.2 has no string loader (debian-deps.md P4): the scene text goes into a virtual file
// system. mjVFS is a ~2 MB struct of fixed arrays, so it lives on the heap and only for the
// duration of the load.
#include <mujoco/mujoco.h>

#include <cstring>
#include <memory>
#include <string>
#include <string_view>

#include "failbank/core/error.hpp"

namespace failbank::arena {

namespace detail {
struct ModelDeleter {
  void operator()(mjModel* m) const noexcept { mj_deleteModel(m); }
};
struct DataDeleter {
  void operator()(mjData* d) const noexcept { mj_deleteData(d); }
};
struct VfsDeleter {
  void operator()(mjVFS* v) const noexcept {
    mj_deleteVFS(v);
    delete v;
  }
};
}  // namespace detail

using ModelPtr = std::unique_ptr<mjModel, detail::ModelDeleter>;
using DataPtr = std::unique_ptr<mjData, detail::DataDeleter>;

/// Compile an MJCF document held in memory. `name` is the virtual file name (it appears in
/// MuJoCo's error messages and in ours). Throws failbank::format_error on a compile error.
inline ModelPtr load_xml_string(std::string_view xml, const std::string& name = "arena.xml") {
  std::unique_ptr<mjVFS, detail::VfsDeleter> vfs(new mjVFS);
  mj_defaultVFS(vfs.get());
  const int size = static_cast<int>(xml.size());
  if (mj_makeEmptyFileVFS(vfs.get(), name.c_str(), size) != 0)
    throw io_error(ErrorSite{name, "", ""}, "mj_makeEmptyFileVFS failed (VFS full or name too long)");
  const int index = mj_findFileVFS(vfs.get(), name.c_str());
  if (index < 0) throw io_error(ErrorSite{name, "", ""}, "mj_findFileVFS did not find the file just created");
  std::memcpy(vfs->filedata[index], xml.data(), xml.size());
  char err[1000] = {0};
  mjModel* m = mj_loadXML(name.c_str(), vfs.get(), err, static_cast<int>(sizeof(err)));
  if (m == nullptr) throw format_error(ErrorSite{name, "", "mujoco"}, std::string("MJCF compile failed: ") + err);
  return ModelPtr(m);
}

/// The geom / body id of a named element, or a format_error naming it.
inline int require_id(const mjModel* m, mjtObj type, const std::string& name) {
  const int id = mj_name2id(m, type, name.c_str());
  if (id < 0) throw format_error(ErrorSite{"arena.xml", "", name}, "element missing from the compiled scene");
  return id;
}

}  // namespace failbank::arena
