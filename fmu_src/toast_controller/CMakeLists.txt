# The native TOAST controller's C library (libtoast_native.so: the ctypes binding
# toast_controller/native.py and the tests use it).
#   cmake -S fmu_src/toast_controller -B build/native && cmake --build build/native
# toast_controller.native.ensure_library() does this on demand.
cmake_minimum_required(VERSION 3.16)
project(toast_native C)

set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(TOAST_NATIVE_SOURCES
    "${CMAKE_CURRENT_SOURCE_DIR}/tc_format.c" "${CMAKE_CURRENT_SOURCE_DIR}/tc_model.c"
    "${CMAKE_CURRENT_SOURCE_DIR}/tc_linalg.c" "${CMAKE_CURRENT_SOURCE_DIR}/tc_cost.c"
    "${CMAKE_CURRENT_SOURCE_DIR}/tc_smppi.c" "${CMAKE_CURRENT_SOURCE_DIR}/tc_unit.c"
    "${CMAKE_CURRENT_SOURCE_DIR}/tc_pool.c" "${CMAKE_CURRENT_SOURCE_DIR}/tc_model_f64.c"
    "${CMAKE_CURRENT_SOURCE_DIR}/tc_smppi_f64.c" "${CMAKE_CURRENT_SOURCE_DIR}/tc_noise.c")
# -ffp-contract=off: no fused multiply-add, so every float32 operation rounds as torch's does;
# -fno-trapping-math: FP operations may be speculated (no value changes: IEEE rounding, no
# reassociation), which lets the compiler vectorise the branch-free tanh loop
set(TOAST_NATIVE_FLAGS -Wall -Wextra -Wpedantic -Werror -fvisibility=hidden -ffp-contract=off -fno-trapping-math)

add_library(toast_native SHARED ${TOAST_NATIVE_SOURCES})
target_compile_options(toast_native PRIVATE ${TOAST_NATIVE_FLAGS})
# the rollout's thread pool (tc_pool.c): glibc's pthreads (in libc itself from glibc 2.34)
set(THREADS_PREFER_PTHREAD_FLAG ON)
find_package(Threads REQUIRED)
target_link_libraries(toast_native PRIVATE m Threads::Threads)
target_link_options(toast_native PRIVATE -Wl,--no-undefined)
# the same symbol versions as the controller FMU (GLIBC_2.17 at most), so the in-process library
# and the FMU call the same libm code on any machine
include("${CMAKE_CURRENT_SOURCE_DIR}/../common/glibc_compat.cmake")
toast_portable_glibc(toast_native THREADS)

# the driver valgrind runs (tests/test_native_controller.py)
add_executable(tc_memcheck "${CMAKE_CURRENT_SOURCE_DIR}/tc_memcheck.c")
target_compile_options(tc_memcheck PRIVATE ${TOAST_NATIVE_FLAGS})
target_link_libraries(tc_memcheck PRIVATE toast_native m Threads::Threads)
