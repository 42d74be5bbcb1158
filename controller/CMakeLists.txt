# exo_plan: the controller-side consumer of data/planner/planner_aoti.pt2 (AOTInductor package).
# Built against the libtorch that ships inside the torch wheel:
#   cmake -S controller -B build/controller \
#     -DCMAKE_PREFIX_PATH="$(.venv/bin/python -c 'import torch; print(torch.utils.cmake_prefix_path)')"
#   cmake --build build/controller -j1
cmake_minimum_required(VERSION 3.18)
project(exo_plan LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Torch REQUIRED)

add_executable(exo_plan src/exo_plan.cpp)
target_link_libraries(exo_plan PRIVATE "${TORCH_LIBRARIES}")
target_compile_options(exo_plan PRIVATE -Wall -Wextra)
# Find libtorch's shared libraries at run time without LD_LIBRARY_PATH.
set_target_properties(exo_plan PROPERTIES BUILD_RPATH "${TORCH_INSTALL_PREFIX}/lib"
                                          INSTALL_RPATH "${TORCH_INSTALL_PREFIX}/lib")
