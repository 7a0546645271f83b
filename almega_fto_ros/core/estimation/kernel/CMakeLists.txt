# The compiled kernel of the momentum observers: one Python extension module, _kernel, built
# against Pinocchio's CMake package wherever it is installed (the pin wheel's cmeel.prefix, a
# ROS install under /opt/ros, a system install), found through CMAKE_PREFIX_PATH.
# setup.py runs this for pip install, scripts/env.sh and colcon build alike.
cmake_minimum_required(VERSION 3.18)  # UNITY_BUILD_MODE GROUP
project(almega_fto_kernel LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(pinocchio REQUIRED)
find_package(Python REQUIRED COMPONENTS Interpreter Development.Module)
find_package(pybind11 CONFIG REQUIRED)

# NO_EXTRAS: no link-time optimization, as the previous setuptools build (LTO compiles the
# whole module again at link time).
pybind11_add_module(_kernel MODULE NO_EXTRAS bindings.cpp)
# The bag read's bindings (the submodule _kernel.bag).
target_sources(_kernel PRIVATE bindings_bag.cpp)
# The simulator's plant's bindings.
target_sources(_kernel PRIVATE bindings_plant.cpp)
# A model from its text (model_text.py writes it), compiled once for both.
target_sources(_kernel PRIVATE model_text.cpp)
target_include_directories(_kernel PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/include)
# The model and its algorithms: Pinocchio's headers target (its compile
# definitions, Eigen, Boost) and the pinocchio_default library with its explicit template
# instantiations. Not the target pinocchio::pinocchio_default itself: it carries
# PINOCCHIO_WITH_COLLISION, which pulls coal's headers into every file (a slower build for
# nothing the kernel uses).
target_link_libraries(_kernel PRIVATE pinocchio::pinocchio_headers
                      $<TARGET_FILE:pinocchio::pinocchio_default>)
target_compile_definitions(_kernel PRIVATE PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION)
target_compile_options(_kernel PRIVATE -O2 -g0 -Wno-deprecated-declarations)
# The plant equals the Python reference to roundoff: no fused multiply-add where the Python
# rounds each product (the default on targets with FMA, e.g. aarch64).
set_source_files_properties(bindings_plant.cpp PROPERTIES COMPILE_OPTIONS -ffp-contract=off)
# The module is copied next to the package's sources (setup.py); it finds Pinocchio's
# libraries where it was linked against them.
set_target_properties(_kernel PROPERTIES BUILD_WITH_INSTALL_RPATH OFF)
# One unity file for the observers', the bag read's bindings and the model text: pybind11's and
# Pinocchio's headers parsed once for the three (the plant, with its own options, apart).
set_target_properties(_kernel PROPERTIES UNITY_BUILD ON UNITY_BUILD_MODE GROUP)
set_source_files_properties(bindings.cpp bindings_bag.cpp model_text.cpp PROPERTIES
                            UNITY_GROUP bindings)
