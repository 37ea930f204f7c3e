cmake_minimum_required(VERSION 3.22)
project(ile VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM)
  # Without this sloppiness ccache refuses every compile that uses a precompiled header; base_dir makes its keys
  # relative to the checkout, so a fresh clone elsewhere (CI's) reuses what an earlier build compiled.
  set(CMAKE_CXX_COMPILER_LAUNCHER ${CMAKE_COMMAND} -E env
      CCACHE_SLOPPINESS=pch_defines,time_macros,include_file_mtime,include_file_ctime
      CCACHE_BASEDIR=${PROJECT_SOURCE_DIR} ${CCACHE_PROGRAM})
endif()

# Everywhere alike, so that the stages' precompiled headers stay compatible and Eigen compiles one way in every
# target: its products go to BLAS (OpenBLAS here).
add_compile_definitions(ILE_VERSION="${PROJECT_VERSION}" EIGEN_USE_BLAS)

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(BLAS REQUIRED)
find_package(OpenMP REQUIRED)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs features2d objdetect)
find_package(ZLIB REQUIRED)
find_package(OpenSSL 3 REQUIRED COMPONENTS Crypto)
find_package(HDF5 REQUIRED COMPONENTS CXX)
find_package(nlohmann_json 3 REQUIRED)
find_package(spdlog REQUIRED)
find_package(CLI11 REQUIRED)
find_package(tomlplusplus 3 REQUIRED)
find_package(Torch REQUIRED)
find_package(GTest REQUIRED)
# oneDNN, the library LibTorch runs its convolutions on (Debian's libdnnl-dev, the same libdnnl.so.2). Found
# directly: its CMake package insists on OpenCL headers for a GPU runtime ILE does not use.
find_path(DNNL_INCLUDE_DIR dnnl.hpp REQUIRED)
find_library(DNNL_LIBRARY dnnl REQUIRED)

# One library per stage; a stage links only the stages below it, so CMake enforces the one-way flow of
# ILE_STAGES, and tests/layering.sh checks that no source includes a header of a stage above its own (nor a
# product one the lab's). runtime (process settings, thread policy; ATen, OpenCV and spdlog only) comes first, so
# that the Recognizer (io) applies its threads as the experiment does; dist (LibTorch's c10d only) is below train
# and learner, which shard their work over its ranks.
set(ILE_STAGES runtime data vision encoders dist descriptors memory train learner eval io experiment cli ros lab)
function(ile_add_stage name)
  cmake_parse_arguments(STAGE "" "" "SOURCES;DEPS" ${ARGN})
  add_library(ile_${name} STATIC ${STAGE_SOURCES})
  target_include_directories(ile_${name} PUBLIC ${PROJECT_SOURCE_DIR}/include)
  target_compile_options(ile_${name} PRIVATE -Wall -Wextra)
  target_link_libraries(ile_${name} PUBLIC ${STAGE_DEPS})
endfunction()

ile_add_stage(runtime
  SOURCES src/runtime/runtime.cpp src/runtime/cores.cpp
  DEPS ${TORCH_LIBRARIES} opencv_core spdlog::spdlog)
ile_add_stage(data
  SOURCES src/data/error.cpp src/data/stream.cpp src/data/fashion_mnist.cpp src/data/csv.cpp src/data/manifest.cpp
          src/data/image_pack.cpp src/data/hdf5.cpp src/data/core50.cpp src/data/mhri.cpp src/data/sha256.cpp src/data/utf8.cpp
          src/data/label.cpp
  DEPS opencv_core opencv_imgproc opencv_imgcodecs ZLIB::ZLIB HDF5::HDF5 OpenSSL::Crypto)
ile_add_stage(vision
  SOURCES src/vision/image.cpp
  DEPS ile_data opencv_imgproc)
ile_add_stage(encoders
  SOURCES src/encoders/encoder.cpp src/encoders/mobilenet_v2.cpp src/encoders/resnet.cpp src/encoders/vgg.cpp
          src/encoders/weights.cpp src/encoders/preprocess.cpp
          src/encoders/inference_graph.cpp src/encoders/cpu_isa.cpp src/encoders/batch_norm.cpp
  DEPS ile_vision ${TORCH_LIBRARIES})
target_include_directories(ile_encoders PRIVATE ${DNNL_INCLUDE_DIR})
target_link_libraries(ile_encoders PRIVATE ${DNNL_LIBRARY})
target_precompile_headers(ile_encoders PRIVATE <torch/torch.h>)
# Torch's targets define USE_C10D_GLOO, which c10d's ProcessGroupGloo.hpp needs; the small sums use Gloo's own
# pairs too (libgloo, which Debian's libtorch links).
find_library(GLOO_LIBRARY gloo REQUIRED)
ile_add_stage(dist
  SOURCES src/dist/world.cpp src/dist/store.cpp src/dist/jobs.cpp
  DEPS ${TORCH_LIBRARIES} ${GLOO_LIBRARY} spdlog::spdlog)
ile_add_stage(descriptors
  SOURCES src/descriptors/raw.cpp src/descriptors/hc_rgb.cpp src/descriptors/hog.cpp
          src/descriptors/bow_orb.cpp src/descriptors/encoder_descriptor.cpp src/descriptors/factory.cpp
  DEPS ile_encoders Eigen3::Eigen ${BLAS_LIBRARIES} opencv_features2d opencv_objdetect)
ile_add_stage(train
  SOURCES src/train/finetuner.cpp src/train/softmax_regression.cpp
  DEPS ile_descriptors ile_memory ile_dist)
target_precompile_headers(ile_train REUSE_FROM ile_encoders)
# The cluster memory needs Eigen and BLAS only: no OpenCV, no LibTorch.
ile_add_stage(memory
  SOURCES src/memory/metric.cpp src/memory/cluster_memory.cpp
  DEPS Eigen3::Eigen ${BLAS_LIBRARIES})
# Private: OpenMP's flags would otherwise reach every dependent and invalidate their precompiled headers.
target_link_libraries(ile_memory PRIVATE OpenMP::OpenMP_CXX)
target_link_libraries(ile_runtime PRIVATE OpenMP::OpenMP_CXX)  # set_threads_of_this_thread
ile_add_stage(learner
  SOURCES src/learner/view_store.cpp src/learner/learner.cpp
  DEPS ile_train)
ile_add_stage(eval
  SOURCES src/eval/metrics.cpp src/eval/evaluator.cpp src/eval/chart.cpp
  DEPS ile_learner)
ile_add_stage(io
  SOURCES src/io/atomic_file.cpp src/io/csv.cpp src/io/output.cpp src/io/run_folder.cpp src/io/results.cpp
          src/io/report.cpp src/io/checkpoint.cpp
          src/io/bundle.cpp src/io/recognizer.cpp
  DEPS ile_eval ile_runtime nlohmann_json::nlohmann_json spdlog::spdlog)
target_precompile_headers(ile_io REUSE_FROM ile_encoders)

# What an experiment is and how it runs (learns, checkpoints, resumes, writes), apart from how the command line
# asks for it and shows its progress.
ile_add_stage(experiment
  SOURCES src/experiment/variant.cpp src/experiment/spec.cpp src/experiment/pipeline.cpp
          src/experiment/cost_model.cpp src/experiment/runner.cpp
  DEPS ile_io spdlog::spdlog)
target_precompile_headers(ile_experiment REUSE_FROM ile_encoders)

# The command line: every product command, as a library so that the lab can build on it.
ile_add_stage(cli
  SOURCES src/cli/options.cpp src/cli/experiment.cpp src/cli/run.cpp src/cli/ablate.cpp src/cli/forgetting.cpp
          src/cli/info.cpp src/cli/vocab.cpp src/cli/weights.cpp src/cli/embed.cpp src/cli/data.cpp
          src/cli/export.cpp src/cli/report.cpp src/cli/progress.cpp src/cli/distributed.cpp src/cli/launch.cpp
          src/cli/protocols.cpp
  DEPS ile_io ile_experiment spdlog::spdlog CLI11::CLI11 tomlplusplus::tomlplusplus)
target_precompile_headers(ile_cli PRIVATE <torch/torch.h>)

# The lab, apart from the product: the benchmarks and the synthetic CORe50 generator. It builds on cli; nothing
# of the product includes it, and only the `ile` executable links it.
ile_add_stage(lab
  SOURCES src/lab/synth_core50.cpp src/lab/synth_core50_command.cpp src/lab/bench_support.cpp src/lab/bench.cpp
          src/lab/bench_classify.cpp src/lab/bench_datasets.cpp src/lab/bench_step.cpp src/lab/bench_dist.cpp
          src/lab/bench_contention.cpp
  DEPS ile_cli)
target_include_directories(ile_lab PRIVATE ${PROJECT_SOURCE_DIR}/src)
target_precompile_headers(ile_lab REUSE_FROM ile_cli)

# The `ile` executable: the product's commands and, under `ile bench` and `ile data`, the lab's.
add_executable(ile src/main.cpp)
target_include_directories(ile PRIVATE ${PROJECT_SOURCE_DIR}/src)
target_compile_options(ile PRIVATE -Wall -Wextra)
target_link_libraries(ile PRIVATE ile_cli ile_lab)

enable_testing()
find_program(ILE_PYTHON python3 PATHS /usr/bin NO_DEFAULT_PATH REQUIRED)  # Debian's, which has torch
# The official CORe50 metadata (filelists, no images) that the CORe50 tests parse.
find_path(ILE_CORE50_METADATA NIC_v2_79/run0/train_batch_00_filelist.txt
          PATHS ${PROJECT_SOURCE_DIR}/../shared/data/core50 /work/shared/data/core50 NO_DEFAULT_PATH
          DOC "folder of the official CORe50 filelists used by the tests")
set(ILE_TEST_ENV "ILE_BINARY=$<TARGET_FILE:ile>;ILE_SOURCE_DIR=${PROJECT_SOURCE_DIR};ILE_PYTHON=${ILE_PYTHON};ILE_CORE50_METADATA=${ILE_CORE50_METADATA}")

# Registers tests/<stage>/test-<name>.cpp as one CTest executable. AVX2_PASS runs it a second time on oneDNN's
# and ATen's AVX2 kernels (DNNL_MAX_CPU_ISA, ATEN_CPU_CAPABILITY), which sum in another order than AVX-512's:
# an AVX-512 machine then also checks what an AVX2-only one computes. SERIAL runs it alone: its ranks time each other out.
function(ile_add_test stage name)
  cmake_parse_arguments(TEST "AVX2_PASS;SERIAL;TORCH" "" "LIBS" ${ARGN})
  set(target test-${name})
  add_executable(${target} tests/${stage}/test-${name}.cpp)
  target_include_directories(${target} PRIVATE ${PROJECT_SOURCE_DIR}/tests)
  target_link_libraries(${target} PRIVATE ${TEST_LIBS} GTest::gtest_main)
  if(TEST_TORCH)  # the test includes torch/torch.h: the stages' precompiled one saves a minute a test
    target_precompile_headers(${target} REUSE_FROM ile_encoders)
  endif()
  add_test(NAME ${target} COMMAND ${target})
  # `ctest -j2` runs two tests at once on two cores: one thread each, unless a test sets its own count, since
  # two 2-thread OpenMP processes on two cores slow each other down many times over. A SERIAL test has both.
  set(environment "${ILE_TEST_ENV}")
  if(TEST_SERIAL)
    set_tests_properties(${target} PROPERTIES RUN_SERIAL TRUE)
  else()
    list(APPEND environment "OMP_NUM_THREADS=1")
  endif()
  set_tests_properties(${target} PROPERTIES ENVIRONMENT "${environment}")
  if(TEST_AVX2_PASS)
    add_test(NAME ${target}-avx2 COMMAND ${target})
    set_tests_properties(${target}-avx2 PROPERTIES ENVIRONMENT "${environment};DNNL_MAX_CPU_ISA=AVX2;ATEN_CPU_CAPABILITY=avx2")
  endif()
endfunction()

ile_add_test(data fashion-mnist LIBS ile_data)
ile_add_test(data manifest LIBS ile_data)
ile_add_test(data image-pack LIBS ile_data)
ile_add_test(data core50 LIBS ile_data)
ile_add_test(data mhri LIBS ile_data)
ile_add_test(descriptors descriptors LIBS ile_descriptors)
ile_add_test(descriptors bow-orb LIBS ile_descriptors)
ile_add_test(encoders networks LIBS ile_encoders TORCH AVX2_PASS)
ile_add_test(encoders weights LIBS ile_encoders TORCH)
ile_add_test(encoders parity LIBS ile_encoders TORCH AVX2_PASS)
ile_add_test(encoders preprocess LIBS ile_encoders TORCH)
ile_add_test(encoders batch-norm LIBS ile_encoders TORCH)
ile_add_test(dist world LIBS ile_dist ile_encoders TORCH AVX2_PASS)
ile_add_test(memory metric LIBS ile_memory)
ile_add_test(memory cluster-memory LIBS ile_memory)
ile_add_test(train finetuner LIBS ile_train ile_eval AVX2_PASS TORCH)
ile_add_test(learner learner LIBS ile_eval AVX2_PASS)
ile_add_test(eval metrics LIBS ile_eval)
ile_add_test(io results LIBS ile_io)
ile_add_test(io checkpoint LIBS ile_io TORCH)
ile_add_test(runtime threads LIBS ile_runtime SERIAL)
ile_add_test(experiment variant LIBS ile_experiment)
ile_add_test(experiment spec LIBS ile_experiment TORCH)
ile_add_test(experiment runner LIBS ile_experiment TORCH)
ile_add_test(cli run LIBS ile_io)
ile_add_test(cli resume LIBS ile_io)
ile_add_test(cli bundle LIBS ile_io)
ile_add_test(cli retrain LIBS ile_io TORCH)
ile_add_test(cli outputs LIBS ile_io)
ile_add_test(cli dist LIBS ile_io SERIAL TORCH)
ile_add_test(cli readme-keys LIBS ile_io)
ile_add_test(lab synth-core50 LIBS ile_lab)
ile_add_test(lab benchmarks LIBS ile_io)
ile_add_test(lab bench-step LIBS ile_io)
ile_add_test(lab bench-dist LIBS ile_io ile_encoders SERIAL TORCH)
add_dependencies(test-run ile)
add_dependencies(test-benchmarks ile)
add_dependencies(test-resume ile)
add_dependencies(test-bundle ile)
add_dependencies(test-retrain ile)
add_dependencies(test-bench-step ile)
add_dependencies(test-outputs ile)
add_dependencies(test-dist ile)
add_dependencies(test-readme-keys ile)
add_dependencies(test-bench-dist ile)
# The stage order, enforced: no include of a stage above (tests/layering.py), and the check itself refuses a
# made-up tree's violations.
add_test(NAME layering COMMAND ${ILE_PYTHON} ${PROJECT_SOURCE_DIR}/tests/layering.py ${PROJECT_SOURCE_DIR})
add_test(NAME layering-self-test COMMAND ${ILE_PYTHON} ${PROJECT_SOURCE_DIR}/tests/layering.py --self-test)
# The libFuzzer targets of tests/fuzz (clang, ASan, UBSan; built by scripts/fuzz.sh into build/fuzz): replay
# every seed corpus, then fuzz each parser for 10 s from a fixed seed, so that a run repeats (README). Alone, as the clang build and the fuzzers use both cores.
add_test(NAME fuzz-parsers COMMAND ${PROJECT_SOURCE_DIR}/scripts/fuzz.sh 10)
set_tests_properties(fuzz-parsers PROPERTIES RUN_SERIAL TRUE TIMEOUT 1500
                     ENVIRONMENT "FUZZ_NICE=0;FUZZ_BUILD_JOBS=2;ILE_BUILD_DIR=${CMAKE_BINARY_DIR};FUZZ_ARGS=-seed=3")

# The ROS 1 node (ile-ros) and its messages (ile_msgs), when Debian's ROS packages are installed
# (scripts/setup.sh installs them). The messages are generated with ROS's own generators (gencpp, genpy,
# actionlib's genaction) for C++ and Python, so that rostopic, rosservice and rospy clients read them;
# build/ros/setup.sh puts them on ROS_PACKAGE_PATH and PYTHONPATH.
# roscpp by pkg-config, image_transport and cv_bridge (headers in /usr/include) directly: their CMake packages
# pull in Debian's pluginlib, whose CMake package is ROS 2's (ament).
find_package(PkgConfig REQUIRED)
pkg_check_modules(ROSCPP QUIET IMPORTED_TARGET roscpp)
if(ROSCPP_FOUND)
  find_library(IMAGE_TRANSPORT_LIBRARY image_transport REQUIRED)
  find_library(CV_BRIDGE_LIBRARY cv_bridge REQUIRED)
  find_library(ROSBAG_LIBRARY rosbag REQUIRED)
  find_library(ACTIONLIB_LIBRARY actionlib REQUIRED)
  find_library(ROSBAG_STORAGE_LIBRARY rosbag_storage REQUIRED)
  find_library(CLASS_LOADER_LIBRARY class_loader REQUIRED)
  find_library(CONSOLE_BRIDGE_LIBRARY console_bridge REQUIRED)
  set(ROSBAG_LIBRARIES ${ROSBAG_LIBRARY} ${ROSBAG_STORAGE_LIBRARY} ${CLASS_LOADER_LIBRARY} ${CONSOLE_BRIDGE_LIBRARY})
  # rosbag/bag.h includes Debian's pluginlib, whose headers include those of class_loader, ament_index_cpp,
  # rcpputils and rcutils, each under /usr/include/<package>/.
  set(ROSBAG_INCLUDE_DIRS)
  foreach(header pluginlib/class_loader.hpp class_loader/class_loader.hpp ament_index_cpp/get_resource.hpp
                 rcpputils/filesystem_helper.hpp rcutils/logging_macros.h)
    get_filename_component(package ${header} DIRECTORY)
    find_path(ROSBAG_${package}_INCLUDE_DIR ${header} PATH_SUFFIXES ${package} REQUIRED)
    list(APPEND ROSBAG_INCLUDE_DIRS ${ROSBAG_${package}_INCLUDE_DIR})
  endforeach()
  set(ILE_MSGS ${PROJECT_SOURCE_DIR}/src/ros/ile_msgs)
  set(ILE_ROS_OUT ${CMAKE_BINARY_DIR}/ros)
  set(ile_action_messages Action ActionGoal ActionResult ActionFeedback Goal Result Feedback)
  list(TRANSFORM ile_action_messages PREPEND ${ILE_ROS_OUT}/action_msg/Retrain)
  list(TRANSFORM ile_action_messages APPEND .msg)
  add_custom_command(OUTPUT ${ile_action_messages}
    COMMAND ${ILE_PYTHON} /usr/lib/actionlib_msgs/genaction.py ${ILE_MSGS}/action/Retrain.action
            -o ${ILE_ROS_OUT}/action_msg
    DEPENDS ${ILE_MSGS}/action/Retrain.action VERBATIM)
  set(ile_msg_files ${ILE_MSGS}/msg/Recognition.msg ${ile_action_messages})
  set(ile_srv_files ${ILE_MSGS}/srv/Teach.srv ${ILE_MSGS}/srv/Classify.srv)
  set(ile_msg_search -I ile_msgs:${ILE_MSGS}/msg -I ile_msgs:${ILE_ROS_OUT}/action_msg
      -I std_msgs:/usr/share/std_msgs/msg -I sensor_msgs:/usr/share/sensor_msgs/msg
      -I geometry_msgs:/usr/share/geometry_msgs/msg -I actionlib_msgs:/usr/share/actionlib_msgs/msg)
  set(ile_msgs_outputs)
  foreach(file ${ile_msg_files} ${ile_srv_files})
    get_filename_component(name ${file} NAME_WE)
    get_filename_component(extension ${file} LAST_EXT)
    set(headers ${ILE_ROS_OUT}/include/ile_msgs/${name}.h)
    if(extension STREQUAL ".srv")
      list(APPEND headers ${ILE_ROS_OUT}/include/ile_msgs/${name}Request.h ${ILE_ROS_OUT}/include/ile_msgs/${name}Response.h)
      set(python ${ILE_ROS_OUT}/python/ile_msgs/srv/_${name}.py)
      set(python_generator /usr/lib/genpy/gensrv_py.py)
    else()
      set(python ${ILE_ROS_OUT}/python/ile_msgs/msg/_${name}.py)
      set(python_generator /usr/lib/genpy/genmsg_py.py)
    endif()
    get_filename_component(python_dir ${python} DIRECTORY)
    add_custom_command(OUTPUT ${headers} ${python}
      COMMAND ${ILE_PYTHON} /usr/lib/gencpp/gen_cpp.py ${file} -p ile_msgs -o ${ILE_ROS_OUT}/include/ile_msgs
              -e /usr/share/gencpp ${ile_msg_search}
      COMMAND ${ILE_PYTHON} ${python_generator} ${file} -p ile_msgs -o ${python_dir} ${ile_msg_search}
      DEPENDS ${file} ${ile_action_messages} VERBATIM)
    list(APPEND ile_msgs_outputs ${headers} ${python})
  endforeach()
  add_custom_command(OUTPUT ${ILE_ROS_OUT}/python/ile_msgs/__init__.py
    COMMAND ${ILE_PYTHON} /usr/lib/genpy/genmsg_py.py --initpy -o ${ILE_ROS_OUT}/python/ile_msgs/msg
    COMMAND ${ILE_PYTHON} /usr/lib/genpy/gensrv_py.py --initpy -o ${ILE_ROS_OUT}/python/ile_msgs/srv
    COMMAND ${CMAKE_COMMAND} -E touch ${ILE_ROS_OUT}/python/ile_msgs/__init__.py
    DEPENDS ${ile_msgs_outputs} VERBATIM)
  add_custom_target(ile_msgs DEPENDS ${ile_msgs_outputs} ${ILE_ROS_OUT}/python/ile_msgs/__init__.py)
  # Two ROS packages under build/ros/share, for rospack and roslaunch: ile_msgs (the message sources) and ile_ros
  # (the node). build/ros/setup.sh, sourced by people and tests, puts them on ROS_PACKAGE_PATH and the Python
  # messages on PYTHONPATH, for rostopic, rosservice and rospy.
  file(MAKE_DIRECTORY ${ILE_ROS_OUT}/share/ile_ros)
  file(CREATE_LINK ${ILE_MSGS} ${ILE_ROS_OUT}/share/ile_msgs SYMBOLIC)
  file(WRITE ${ILE_ROS_OUT}/share/ile_ros/package.xml
       "<?xml version=\"1.0\"?>\n<package format=\"2\">\n  <name>ile_ros</name>\n  <version>${PROJECT_VERSION}</version>\n"
       "  <description>ile-ros, the ROS node of ILE (incrementally learned embeddings).</description>\n"
       "  <maintainer email=\"ile@localhost\">ILE</maintainer>\n  <license>BSD</license>\n"
       "  <depend>ile_msgs</depend>\n</package>\n")
  file(WRITE ${ILE_ROS_OUT}/setup.sh
       "export ROS_PACKAGE_PATH=${ILE_ROS_OUT}/share\${ROS_PACKAGE_PATH:+:\$ROS_PACKAGE_PATH}\n"
       "export PYTHONPATH=${ILE_ROS_OUT}/python\${PYTHONPATH:+:\$PYTHONPATH}\n")

  # The node's work without ROS (FrameRecognizer), sensor_msgs/Image conversion, and `ile data bag`, which the
  # `ile` executable then registers.
  ile_add_stage(ros
    SOURCES src/ros/frame_recognizer.cpp src/ros/image_message.cpp src/ros/bag_command.cpp
    DEPS ile_cli PkgConfig::ROSCPP ${CV_BRIDGE_LIBRARY} ${ROSBAG_LIBRARIES})
  target_include_directories(ile_ros PRIVATE ${PROJECT_SOURCE_DIR}/src ${ROSBAG_INCLUDE_DIRS})
  target_link_libraries(ile PRIVATE ile_ros)
  target_compile_definitions(ile PRIVATE ILE_WITH_ROS)
  # The lab's `ile bench ros`, a client of the node's messages.
  target_sources(ile_lab PRIVATE src/lab/bench_ros.cpp)
  target_include_directories(ile_lab PRIVATE ${ILE_ROS_OUT}/include)
  target_link_libraries(ile_lab PRIVATE PkgConfig::ROSCPP ${ACTIONLIB_LIBRARY})
  add_dependencies(ile_lab ile_msgs)
  add_executable(ile-ros src/ros/node.cpp)
  add_dependencies(ile-ros ile_msgs)
  target_compile_options(ile-ros PRIVATE -Wall -Wextra)
  target_include_directories(ile-ros PRIVATE ${ILE_ROS_OUT}/include)
  target_link_libraries(ile-ros PRIVATE ile_ros ${IMAGE_TRANSPORT_LIBRARY} ${ACTIONLIB_LIBRARY})
  add_custom_command(TARGET ile-ros POST_BUILD
    COMMAND ${CMAKE_COMMAND} -E create_symlink $<TARGET_FILE:ile-ros> ${ILE_ROS_OUT}/share/ile_ros/ile-ros VERBATIM)
else()
  message(STATUS "ROS 1 (roscpp) not found: ile-ros is not built (scripts/setup.sh installs it)")
endif()
if(ROSCPP_FOUND)
  ile_add_test(ros ros-node LIBS ile_io PkgConfig::ROSCPP ${ACTIONLIB_LIBRARY})
  ile_add_test(ros data-bag LIBS ile_io PkgConfig::ROSCPP ${ROSBAG_LIBRARIES})
  add_dependencies(test-data-bag ile)
  target_include_directories(test-data-bag PRIVATE ${ROSBAG_INCLUDE_DIRS})
  ile_add_test(ros frame-recognizer LIBS ile_ros)
  add_dependencies(test-frame-recognizer ile)
  target_include_directories(test-frame-recognizer PRIVATE ${PROJECT_SOURCE_DIR}/src)
  ile_add_test(lab bench-ros LIBS ile_io)
  add_dependencies(test-bench-ros ile ile-ros)
  add_dependencies(test-ros-node ile ile-ros ile_msgs)
  target_include_directories(test-ros-node PRIVATE ${ILE_ROS_OUT}/include)
  set_property(TEST test-ros-node APPEND PROPERTY ENVIRONMENT "ILE_ROS_BINARY=$<TARGET_FILE:ile-ros>"
               "ROS_PACKAGE_PATH=${ILE_ROS_OUT}/share" "PYTHONPATH=${ILE_ROS_OUT}/python")
endif()
