cmake_minimum_required(VERSION 3.26)
project(snowpipe_native LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
# Keep our OpenVDB template instantiations private: exported copies of its static members would
# interpose libopenvdb's own (Python loads the module with its dependencies in one local scope)
# and openvdb::initialize() crashes.
set(CMAKE_CXX_VISIBILITY_PRESET hidden)
set(CMAKE_VISIBILITY_INLINES_HIDDEN ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

# Debian ships FindOpenVDB.cmake in its own folder rather than on the default module path.
list(APPEND CMAKE_MODULE_PATH "/usr/lib/x86_64-linux-gnu/cmake/OpenVDB" "/usr/lib/cmake/OpenVDB")
file(GLOB _openvdb_module_dirs "/usr/lib/*/cmake/OpenVDB")
list(APPEND CMAKE_MODULE_PATH ${_openvdb_module_dirs})

find_package(Python 3.11 COMPONENTS Interpreter Development.Module REQUIRED)
find_package(nanobind CONFIG REQUIRED)
find_package(TBB REQUIRED)
find_package(OpenVDB REQUIRED)
# Debian's Embree 3 (libembree-dev), never the copy inside Mitsuba's wheel.
find_package(embree 3 REQUIRED)

# One translation unit per concept: OpenVDB tools headers are heavy, so splitting keeps
# incremental rebuilds and the 2-core CI build short.
add_library(snowpipe_core STATIC
  native/levelset.cpp
  native/scan_convert.cpp
  native/winding_number.cpp
  native/transport.cpp
  native/deposit.cpp
  native/renormalize.cpp
  native/repose.cpp
  native/drift.cpp
  native/simulation.cpp
  native/fluid.cpp
  native/fluid_advection.cpp
  native/fluid_pressure.cpp
  native/fluid_wind.cpp
  native/flake.cpp
  native/vdb_io.cpp
  native/ray_scene.cpp
  native/floors.cpp
  native/exposure.cpp
)
target_include_directories(snowpipe_core PUBLIC native)
# Inside/outside comes from generalized winding numbers (native/detail/winding_number.h), which
# handle holes without casting rays; Embree casts the exposure method's rays (native/ray_scene.h).
target_link_libraries(snowpipe_core PUBLIC OpenVDB::openvdb TBB::tbb Imath-3_1 embree)
target_compile_options(snowpipe_core PRIVATE -Wall -Wno-deprecated-declarations)

nanobind_add_module(_native STABLE_ABI NB_STATIC
  native/python/module.cpp
  native/python/levelset_py.cpp
  native/python/deposit_py.cpp
  native/python/simulation_py.cpp
  native/python/drift_py.cpp
  native/python/fluid_py.cpp
  native/python/exposure_py.cpp
)
target_link_libraries(_native PRIVATE snowpipe_core)
# snowpipe.core refuses a module built for another version of the Python package.
if(NOT SKBUILD_PROJECT_VERSION)
  message(FATAL_ERROR "build through pip (scikit-build-core), which passes the package version")
endif()
target_compile_definitions(_native PRIVATE SNOWPIPE_VERSION="${SKBUILD_PROJECT_VERSION}")
# Export only the module's entry point: our copies of OpenVDB's inline statics (GNU unique
# symbols) would otherwise bind libopenvdb's references to them and openvdb::initialize() crashes.
target_link_options(_native PRIVATE "-Wl,--version-script=${CMAKE_SOURCE_DIR}/native/python/exports.map")
install(TARGETS _native LIBRARY DESTINATION snowpipe)
