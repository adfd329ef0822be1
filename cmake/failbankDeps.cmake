# Finds failbank's dependencies. Used by the build and, installed, by failbankConfig.cmake, so
# consumers get the same work-arounds for Debian 12's packaging bugs (debian-deps.md P1-P3, P5).
include(CMakeFindDependencyMacro)

if(NOT TARGET Eigen3::Eigen)
  find_package(Eigen3 3.4 REQUIRED NO_MODULE)
endif()
if(NOT TARGET nlohmann_json::nlohmann_json)
  find_package(nlohmann_json 3.11 REQUIRED)
endif()
if(NOT TARGET OpenSSL::Crypto)
  find_package(OpenSSL REQUIRED COMPONENTS Crypto)
endif()

# FCL: Debian names the target `fcl`; newer FCL exports fcl::fcl (keep both working).
set(FAILBANK_HAVE_FCL OFF)
find_package(fcl 0.7 QUIET)
if(TARGET fcl::fcl)
  set(FAILBANK_FCL_TARGET fcl::fcl)
  set(FAILBANK_HAVE_FCL ON)
elseif(TARGET fcl)
  set(FAILBANK_FCL_TARGET fcl)
  set(FAILBANK_HAVE_FCL ON)
endif()

# ALGLIB (optional outside QP solver, shield/alglib_qp.hpp): Debian's libalglib-dev ships a find
# script without a target; wrap it as ALGLIB::alglib.
set(FAILBANK_HAVE_ALGLIB OFF)
if(NOT TARGET ALGLIB::alglib)
  find_package(ALGLIB CONFIG QUIET)
  if(ALGLIB_FOUND AND ALGLIB_LIB AND ALGLIB_INCLUDE_DIRS)
    add_library(ALGLIB::alglib SHARED IMPORTED)
    set_target_properties(ALGLIB::alglib PROPERTIES
      IMPORTED_LOCATION "${ALGLIB_LIB}"
      INTERFACE_INCLUDE_DIRECTORIES "${ALGLIB_INCLUDE_DIRS}")
  endif()
endif()
if(TARGET ALGLIB::alglib)
  set(FAILBANK_HAVE_ALGLIB ON)
endif()

# MuJoCo 2.2: Debian's config needs OpenGL (P1) and lists a missing qhull include dir (P2).
set(FAILBANK_HAVE_MUJOCO OFF)
if(NOT TARGET mujoco::mujoco)
  find_package(mujoco 2.2 CONFIG QUIET)
endif()
if(NOT TARGET mujoco::mujoco)
  find_path(FAILBANK_MUJOCO_INCLUDE_DIR mujoco/mujoco.h)
  find_library(FAILBANK_MUJOCO_LIBRARY NAMES mujoco)
  if(FAILBANK_MUJOCO_INCLUDE_DIR AND FAILBANK_MUJOCO_LIBRARY)
    add_library(mujoco::mujoco SHARED IMPORTED)
    set_target_properties(mujoco::mujoco PROPERTIES
      IMPORTED_LOCATION "${FAILBANK_MUJOCO_LIBRARY}"
      INTERFACE_INCLUDE_DIRECTORIES "${FAILBANK_MUJOCO_INCLUDE_DIR}")
  endif()
endif()
if(TARGET mujoco::mujoco)
  get_target_property(_fb_mj_inc mujoco::mujoco INTERFACE_INCLUDE_DIRECTORIES)
  set(_fb_mj_ok "")
  foreach(_d IN LISTS _fb_mj_inc)
    if(EXISTS "${_d}")
      list(APPEND _fb_mj_ok "${_d}")
    endif()
  endforeach()
  set_target_properties(mujoco::mujoco PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_fb_mj_ok}")
  set(FAILBANK_HAVE_MUJOCO ON)
endif()

# openpi client: Boost.Beast (header-only, libboost-dev) + msgpack-cxx (libmsgpack-cxx-dev,
# whose config is named msgpack and whose target is msgpackc-cxx) + threads.
set(FAILBANK_HAVE_OPENPI OFF)
find_package(Boost 1.74 QUIET)
find_package(msgpack 4 CONFIG QUIET)
find_package(Threads QUIET)
if(TARGET Boost::headers AND TARGET msgpackc-cxx AND TARGET Threads::Threads)
  set(FAILBANK_HAVE_OPENPI ON)
endif()

# MPI runner (mpi/runner.hpp): Open MPI from Debian (libopenmpi-dev, openmpi-bin), CMake's FindMPI.
set(FAILBANK_HAVE_MPI OFF)
find_package(MPI QUIET COMPONENTS CXX)
if(TARGET MPI::MPI_CXX)
  set(FAILBANK_HAVE_MPI ON)
endif()

if(NOT failbank_FIND_QUIETLY)
  message(STATUS "failbank deps: fcl=${FAILBANK_HAVE_FCL} mujoco=${FAILBANK_HAVE_MUJOCO} alglib=${FAILBANK_HAVE_ALGLIB} openpi=${FAILBANK_HAVE_OPENPI} mpi=${FAILBANK_HAVE_MPI}")
endif()
