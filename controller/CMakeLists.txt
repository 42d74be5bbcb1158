# controller/: the C++17 runtime of the exo-lbd planner description (data/planner/).
#   exo_planner         static library (include/exo_planner.h): verify, load, plan()
#   exo_planner_shared  the same as libexo_planner.so with the C ABI (include/exo_planner_c.h),
#                       which pipeline/planner/native.py (the Python binding) loads
#   exo_plan            command line over it
#   exo_double_buffer   the integration pattern: planning thread + double buffer + 1 kHz loop
#   exo_planner_checks  the library's pieces, driven by tests/controller/
# Needs only a C++17 compiler and, at build time, the header-only nlohmann/json (Debian:
# nlohmann-json3-dev). Run-time dependencies: the C and C++ standard libraries.
#   cmake -S controller -B build/controller && cmake --build build/controller -j2
# Compiled for the x86-64 baseline; the two hot loops (rollout, torque) also carry an
# x86-64-v3 clone that glibc picks at load where the CPU has it. -ffp-contract=off keeps every
# clone's arithmetic the same, so a plan is the same bits on every CPU.
# -DEXO_SANITIZE=ON builds everything with AddressSanitizer and UndefinedBehaviorSanitizer.
cmake_minimum_required(VERSION 3.18)
project(exo_planner LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
set(CMAKE_CXX_FLAGS_RELEASE "-O3")
option(EXO_SANITIZE "AddressSanitizer + UndefinedBehaviorSanitizer" OFF)

find_package(nlohmann_json 3 REQUIRED)
find_package(Threads REQUIRED)

set(EXO_FLAGS -Wall -Wextra -ffp-contract=off -fno-math-errno)
if(EXO_SANITIZE)
  list(APPEND EXO_FLAGS -fsanitize=address,undefined -fno-sanitize-recover=all
       -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

set(EXO_SOURCES src/sha256.cpp src/description.cpp src/rollout.cpp src/kinematics.cpp src/adaptation.cpp
    src/dynamics.cpp src/planner.cpp src/c_api.cpp)
# The sources compile once (position-independent) and both libraries are linked from them.
add_library(exo_planner_objects OBJECT ${EXO_SOURCES})
target_include_directories(exo_planner_objects PUBLIC include PRIVATE src)
target_link_libraries(exo_planner_objects PRIVATE nlohmann_json::nlohmann_json)
target_compile_options(exo_planner_objects PRIVATE ${EXO_FLAGS})
add_library(exo_planner STATIC $<TARGET_OBJECTS:exo_planner_objects>)
add_library(exo_planner_shared SHARED $<TARGET_OBJECTS:exo_planner_objects>)
set_target_properties(exo_planner_shared PROPERTIES OUTPUT_NAME exo_planner)
# Every symbol resolved at link time: a missing source is a build error, not a dlopen error.
target_link_options(exo_planner_shared PRIVATE -Wl,--no-undefined)
foreach(lib exo_planner exo_planner_shared)
  target_include_directories(${lib} PUBLIC include)
endforeach()

add_executable(exo_plan src/exo_plan.cpp)
add_executable(exo_double_buffer examples/double_buffer.cpp)
add_executable(exo_planner_checks tests/exo_planner_checks.cpp)
foreach(target exo_plan exo_double_buffer exo_planner_checks)
  target_link_libraries(${target} PRIVATE exo_planner Threads::Threads)
  target_include_directories(${target} PRIVATE src)
  target_compile_options(${target} PRIVATE ${EXO_FLAGS})
endforeach()
target_link_libraries(exo_planner_checks PRIVATE nlohmann_json::nlohmann_json)
