# A C++ control loop built against the installed weaver plugin package:
#   adapters/install-plugin.sh --prefix $HOME/.local
#   cmake -S adapters/examples/cpp -B build -DCMAKE_PREFIX_PATH=$HOME/.local && cmake --build build
cmake_minimum_required(VERSION 3.16)
project(weaver_sim_loop_cpp LANGUAGES CXX)

find_package(weaver_plugin 0.1 REQUIRED)

add_executable(sim_loop_cpp sim_loop.cpp)
target_link_libraries(sim_loop_cpp PRIVATE weaver_plugin::cxx)
# The wrapper never throws: prove it by building the real-time loop without exceptions.
target_compile_options(sim_loop_cpp PRIVATE -Wall -Wextra -Werror -fno-exceptions)
