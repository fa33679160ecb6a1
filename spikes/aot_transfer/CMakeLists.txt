cmake_minimum_required(VERSION 3.18)
project(aot_transfer LANGUAGES CXX)
set(AOT_MARCH "x86-64-v3" CACHE STRING "target ISA level")
find_package(Python 3.11 COMPONENTS Interpreter Development.Module REQUIRED)
find_package(nanobind CONFIG REQUIRED)
find_package(OpenMP REQUIRED)
nanobind_add_module(_aot_transfer STABLE_ABI NB_STATIC src/transfer.cpp)
# Bit for bit with numba: IEEE float32, no contraction into FMA (GCC contracts by default), no fast math.
# -march: a portable baseline (x86-64-v3: AVX2 + FMA, ~2015 on); numba compiles for the host instead.
target_compile_options(_aot_transfer PRIVATE -O3 -ffp-contract=off -fno-fast-math -march=${AOT_MARCH})
target_link_libraries(_aot_transfer PRIVATE OpenMP::OpenMP_CXX)
install(TARGETS _aot_transfer LIBRARY DESTINATION .)
