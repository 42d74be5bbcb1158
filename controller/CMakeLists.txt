# controller/: the C++ consumer of data/planner/ (AOTInductor package + manifest).
#   exo_planner        library (include/exo_planner.h): CPU check, SHA-256, load, checked plan()
#   exo_plan           command line over it
#   exo_double_buffer  the integration pattern: planning thread + double buffer + 1 kHz loop
#   exo_planner_checks the library's pieces, driven by tests/controller/
# Built against the libtorch that ships inside the torch wheel:
#   cmake -S controller -B build/controller \
#     -DCMAKE_PREFIX_PATH="$(.venv/bin/python -c 'import torch; print(torch.utils.cmake_prefix_path)')"
#   cmake --build build/controller -j1
# The code itself is compiled for the x86-64 baseline (no -march): it must run, and refuse with a
# message, on a CPU the package was not compiled for.
cmake_minimum_required(VERSION 3.18)
project(exo_planner LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Torch REQUIRED)
find_package(Threads REQUIRED)

add_library(exo_planner STATIC src/exo_planner.cpp)
target_include_directories(exo_planner PUBLIC include)
target_link_libraries(exo_planner PUBLIC "${TORCH_LIBRARIES}" Threads::Threads)
target_compile_options(exo_planner PRIVATE -Wall -Wextra)

foreach(target exo_plan exo_double_buffer exo_planner_checks)
  if(target STREQUAL "exo_plan")
    add_executable(${target} src/exo_plan.cpp)
  elseif(target STREQUAL "exo_double_buffer")
    add_executable(${target} examples/double_buffer.cpp)
  else()
    add_executable(${target} tests/exo_planner_checks.cpp)
  endif()
  target_link_libraries(${target} PRIVATE exo_planner)
  target_compile_options(${target} PRIVATE -Wall -Wextra)
  # Find libtorch's shared libraries at run time without LD_LIBRARY_PATH.
  set_target_properties(${target} PROPERTIES BUILD_RPATH "${TORCH_INSTALL_PREFIX}/lib"
                                             INSTALL_RPATH "${TORCH_INSTALL_PREFIX}/lib")
endforeach()
