# libFuzzer targets for ILE's file parsers: a standalone project, built with clang next to the main (g++) build.
#
#   cmake -S tests/fuzz -B build/fuzz -G Ninja -DCMAKE_CXX_COMPILER=clang++ -DCMAKE_BUILD_TYPE=RelWithDebInfo
#   ninja -C build/fuzz -j1
#
# (scripts/fuzz.sh does both and runs every target.) Each target compiles the ILE sources under test itself, with
# libFuzzer's coverage instrumentation and ASan + UBSan, and takes everything else those sources call from the
# main build's static libraries (ILE_BUILD_DIR/libile_*.a): an object file given explicitly wins over an archive
# member that defines the same symbols, since the linker only pulls archive members for symbols still undefined.
cmake_minimum_required(VERSION 3.24)  # $<LINK_GROUP:RESCAN,...>
project(ile_fuzz LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "the fuzz targets need clang (libFuzzer): configure with -DCMAKE_CXX_COMPILER=clang++")
endif()

get_filename_component(_ile_root "${CMAKE_CURRENT_SOURCE_DIR}/../.." ABSOLUTE)
set(ILE_SOURCE_DIR "${_ile_root}" CACHE PATH "the ILE repository (include/, src/)")
set(ILE_BUILD_DIR "${_ile_root}/build" CACHE PATH "the main build, whose libile_*.a supply the code not under test")
option(ILE_FUZZ_TOML_HEADER_ONLY
       "compile toml++ into the config target (instrumented) instead of linking libtomlplusplus.so" OFF)

# The main build's archives, as imported libraries. Checked at configure time and, through the dependency on the
# files, again at each build.
set(ILE_STAGES experiment io eval learner train dist descriptors memory encoders vision data runtime)
foreach(stage IN LISTS ILE_STAGES)
  set(archive "${ILE_BUILD_DIR}/libile_${stage}.a")
  if(NOT EXISTS "${archive}")
    message(FATAL_ERROR "${archive} is missing: build the main project first (cmake -S . -B build && ninja -C build)")
  endif()
  add_library(ile_${stage}_archive STATIC IMPORTED)
  set_target_properties(ile_${stage}_archive PROPERTIES IMPORTED_LOCATION "${archive}")
endforeach()

# The packages, found as the top-level CMakeLists.txt finds them.
find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(BLAS REQUIRED)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs features2d objdetect)
find_package(ZLIB REQUIRED)
find_package(OpenSSL 3 REQUIRED COMPONENTS Crypto)
find_package(HDF5 REQUIRED COMPONENTS CXX)
find_package(nlohmann_json 3 REQUIRED)
find_package(CLI11 REQUIRED)
find_package(tomlplusplus 3 REQUIRED)
find_package(spdlog REQUIRED)
find_package(Torch REQUIRED)
find_path(DNNL_INCLUDE_DIR dnnl.hpp REQUIRED)
find_library(DNNL_LIBRARY dnnl REQUIRED)
find_library(GLOO_LIBRARY gloo REQUIRED)  # libile_dist.a's small sums call Gloo's pairs directly
# libile_memory.a is built with g++'s -fopenmp: its GOMP_* calls need GCC's libgomp (clang's OpenMP is libomp).
find_library(GOMP_LIBRARY NAMES gomp libgomp.so.1 REQUIRED
             PATHS /usr/lib/gcc/x86_64-linux-gnu/12 /usr/lib/x86_64-linux-gnu)

# The definitions every stage of the main build gets; EIGEN_USE_BLAS is ile_memory's public one, needed wherever
# its headers are included (one definition of the Eigen templates across both compilers' objects).
file(STRINGS "${ILE_SOURCE_DIR}/CMakeLists.txt" _ile_project REGEX "^project\\(ile VERSION [0-9.]+")
string(REGEX MATCH "[0-9]+\\.[0-9]+\\.[0-9]+" ILE_VERSION "${_ile_project}")
if(NOT ILE_VERSION)
  set(ILE_VERSION "0.0.0")
endif()
add_compile_definitions(ILE_VERSION="${ILE_VERSION}" EIGEN_USE_BLAS)
include_directories(${ILE_SOURCE_DIR}/include ${ILE_SOURCE_DIR}/src ${CMAKE_CURRENT_SOURCE_DIR})

# ASan + UBSan everywhere; a UBSan report aborts (a finding) instead of printing and going on.
set(ILE_SANITIZERS -fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer)

# What the data stage's sources need, and what the stages above need on top.
set(ILE_DATA_DEPS opencv_core opencv_imgproc opencv_imgcodecs ZLIB::ZLIB HDF5::HDF5 OpenSSL::Crypto)
set(ILE_ALL_DEPS ${ILE_DATA_DEPS} opencv_features2d opencv_objdetect Eigen3::Eigen ${BLAS_LIBRARIES} ${GOMP_LIBRARY}
    ${TORCH_LIBRARIES} ${GLOO_LIBRARY} ${DNNL_LIBRARY} nlohmann_json::nlohmann_json CLI11::CLI11 spdlog::spdlog)

# ile_fuzz_target(NAME SOURCES <ILE sources under test> STAGES <archives> DEPS <packages> [DEFINITIONS ...])
# builds fuzz-NAME from fuzz-NAME.cpp.
function(ile_fuzz_target name)
  cmake_parse_arguments(FUZZ "" "" "SOURCES;STAGES;DEPS;DEFINITIONS;INCLUDES" ${ARGN})
  # The parser, instrumented for coverage but without libFuzzer's main.
  set(under_test fuzz-${name}-under-test)
  list(TRANSFORM FUZZ_SOURCES PREPEND "${ILE_SOURCE_DIR}/")
  add_library(${under_test} OBJECT ${FUZZ_SOURCES})
  target_compile_options(${under_test} PRIVATE -fsanitize=fuzzer-no-link ${ILE_SANITIZERS})
  target_compile_definitions(${under_test} PRIVATE ${FUZZ_DEFINITIONS})
  target_include_directories(${under_test} PRIVATE ${FUZZ_INCLUDES})
  target_link_libraries(${under_test} PRIVATE ${FUZZ_DEPS})  # for their include dirs and definitions

  set(archives)
  foreach(stage IN LISTS FUZZ_STAGES)
    list(APPEND archives ile_${stage}_archive)
  endforeach()
  add_executable(fuzz-${name} fuzz-${name}.cpp $<TARGET_OBJECTS:${under_test}>)
  target_compile_options(fuzz-${name} PRIVATE -fsanitize=fuzzer ${ILE_SANITIZERS})
  target_compile_definitions(fuzz-${name} PRIVATE ${FUZZ_DEFINITIONS})
  target_include_directories(fuzz-${name} PRIVATE ${FUZZ_INCLUDES})
  target_link_options(fuzz-${name} PRIVATE -fsanitize=fuzzer ${ILE_SANITIZERS})
  # The archives reference each other both ways at the member level (e.g. io's checkpoint code and learner's
  # state), so the linker rescans them as a group.
  target_link_libraries(fuzz-${name} PRIVATE "$<LINK_GROUP:RESCAN,${archives}>" ${FUZZ_DEPS})
  set_property(GLOBAL APPEND PROPERTY ILE_FUZZ_TARGETS fuzz-${name})
endfunction()

ile_fuzz_target(manifest SOURCES src/data/csv.cpp src/data/manifest.cpp STAGES data DEPS ${ILE_DATA_DEPS})
ile_fuzz_target(core50 SOURCES src/data/core50.cpp STAGES data DEPS ${ILE_DATA_DEPS})
ile_fuzz_target(idx SOURCES src/data/fashion_mnist.cpp STAGES data DEPS ${ILE_DATA_DEPS})
ile_fuzz_target(image-pack SOURCES src/data/image_pack.cpp src/data/hdf5.cpp STAGES data DEPS ${ILE_DATA_DEPS})
ile_fuzz_target(bundle SOURCES src/io/bundle.cpp src/data/sha256.cpp STAGES ${ILE_STAGES} DEPS ${ILE_ALL_DEPS}
                INCLUDES ${DNNL_INCLUDE_DIR})
ile_fuzz_target(checkpoint SOURCES src/io/checkpoint.cpp src/data/hdf5.cpp STAGES ${ILE_STAGES}
                DEPS ${ILE_ALL_DEPS} INCLUDES ${DNNL_INCLUDE_DIR})

# The config reader. By default it links Debian's libtomlplusplus.so as the ile binary does, so coverage and
# sanitizers cover ILE's from_config and CLI11 (header-only) but not the TOML parser itself. ILE_FUZZ_TOML_HEADER_ONLY
# compiles toml++ into the target instead, instrumented: toml++ 3.3.0 (Debian 12) then stops the run within seconds
# on a known bug, UBSan "execution reached an unreachable program point" in
# toml++/impl/unicode_autogenerated.h:44 (is_non_ascii_horizontal_whitespace) for e.g. the 2-byte file "\xc2\xa1";
# upstream marzer/tomlplusplus#295 (and #190), fixed after 3.3.0.
if(ILE_FUZZ_TOML_HEADER_ONLY)
  get_target_property(TOML_INCLUDE_DIRS tomlplusplus::tomlplusplus INTERFACE_INCLUDE_DIRECTORIES)
  ile_fuzz_target(config SOURCES src/cli/options.cpp STAGES ${ILE_STAGES} DEPS ${ILE_ALL_DEPS}
                  INCLUDES ${TOML_INCLUDE_DIRS} DEFINITIONS TOML_HEADER_ONLY=1)
else()
  ile_fuzz_target(config SOURCES src/cli/options.cpp STAGES ${ILE_STAGES}
                  DEPS ${ILE_ALL_DEPS} tomlplusplus::tomlplusplus)
endif()

get_property(_targets GLOBAL PROPERTY ILE_FUZZ_TARGETS)
message(STATUS "fuzz targets: ${_targets}")
