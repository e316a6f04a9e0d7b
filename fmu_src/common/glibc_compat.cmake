# Portable binaries: every FMU's shared library (and libtoast_native, which shares the controller's
# sources) needs at most GLIBC_2.17 and links nothing but libc, libm and, with threads, libpthread
# (tests/test_fmu_portability.py). Included by fmu_src/CMakeLists.txt and
# fmu_src/toast_controller/CMakeLists.txt.
#
# toast_portable_glibc(<target> [THREADS]): on x86_64 glibc, forces glibc_compat.h (the .symver
# directives binding the newer-versioned functions to GLIBC_2.2.5) into every source of <target>;
# THREADS also records libpthread.so.0 as NEEDED (--no-as-needed): before glibc 2.34
# pthread_create@GLIBC_2.2.5 is there, not in libc. Elsewhere (another C library or CPU) it does
# nothing.
include_guard(GLOBAL)
include(CheckSymbolExists)
check_symbol_exists(__GLIBC__ "features.h" TOAST_HAVE_GLIBC)
set(TOAST_GLIBC_COMPAT_HEADER "${CMAKE_CURRENT_LIST_DIR}/glibc_compat.h")

function(toast_portable_glibc target)
  cmake_parse_arguments(_arg "THREADS" "" "" ${ARGN})
  if(NOT TOAST_HAVE_GLIBC OR NOT CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64|amd64)$")
    return()
  endif()
  target_compile_options(${target} PRIVATE "SHELL:-include \"${TOAST_GLIBC_COMPAT_HEADER}\"")
  set_property(TARGET ${target} APPEND PROPERTY OBJECT_DEPENDS "${TOAST_GLIBC_COMPAT_HEADER}")
  if(_arg_THREADS)
    target_link_options(${target} PRIVATE "LINKER:--push-state,--no-as-needed" "-l:libpthread.so.0"
                        "LINKER:--pop-state")
  endif()
endfunction()
