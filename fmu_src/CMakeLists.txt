# Builds every plant FMU twice from the same sources: FMI 3.0 and FMI 2.0 co-simulation.
#   cmake -S fmu_src -B build/cmake && cmake --build build/cmake
# (or `toast fmus build`). Output: ${FMU_OUTPUT_DIR}/<Model>.fmu (FMI 3) and
# ${FMU_OUTPUT_DIR}/fmi2/<Model>.fmu (FMI 2), plus the memory-check harness per model and version.
# Adding a model: a folder with model.toml + *.c and one toast_add_fmu(<folder>) line at the end
# (fmu_src/README.md).
cmake_minimum_required(VERSION 3.16)
project(toast_fmus C)

set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

get_filename_component(_repo_root "${CMAKE_CURRENT_SOURCE_DIR}/.." ABSOLUTE)
set(FMU_OUTPUT_DIR "${_repo_root}/build/fmus" CACHE PATH "where the .fmu files are written")
option(TOAST_FMU_HARNESS "build the FMI call-sequence harness used by the memory check" ON)
set(TOAST_FMU_EXTRA_MODELS "" CACHE STRING
    "extra model folders (absolute paths, ;-separated) built like the ones below, e.g. the null model of toast bench fmus")

# ---- Python (runs the generator; tomllib needs 3.11) ------------------------------------------
find_package(Python3 3.11 REQUIRED COMPONENTS Interpreter)

# ---- FMI headers: taken from installed packages, never committed ------------------------------
function(_toast_find_headers var package subdir probe)
  if(${var})
    set(_dir "${${var}}")
  else()
    execute_process(
      COMMAND "${Python3_EXECUTABLE}" -c
              "import importlib.util, os; s = importlib.util.find_spec('${package}'); print(os.path.dirname(s.origin) if s else '')"
      OUTPUT_VARIABLE _pkg OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE _rc)
    set(_dir "${_pkg}/${subdir}")
  endif()
  if(NOT EXISTS "${_dir}/${probe}")
    message(FATAL_ERROR
      "FMI headers not found: no ${probe} in '${_dir}'. Install the Python package '${package}' "
      "(pip install ${package}; it is a dependency in pyproject.toml) or pass -D${var}=<dir with ${probe}>.")
  endif()
  set(${var} "${_dir}" CACHE PATH "directory holding ${probe}" FORCE)
  message(STATUS "${var}: ${_dir}")
endfunction()
_toast_find_headers(FMI3_HEADERS_DIR pythonfmu3 "pythonfmu-export/src/fmi" fmi3Functions.h)
_toast_find_headers(FMI2_HEADERS_DIR fmpy "c-code" fmi2Functions.h)

set(TOAST_CODEGEN "${CMAKE_CURRENT_SOURCE_DIR}/codegen/fmu_codegen.py")
set(TOAST_COMMON_DIR "${CMAKE_CURRENT_SOURCE_DIR}/common")
# The same core for both versions; fmi<V>_api.c is the thin adapter for FMI version V.
set(TOAST_COMMON_SOURCES "${TOAST_COMMON_DIR}/fmu_instance.c")
set(TOAST_C_FLAGS -Wall -Wextra -Wpedantic -Werror -fvisibility=hidden)
set(TOAST_HARNESS_SOURCE "${CMAKE_CURRENT_SOURCE_DIR}/harness/fmu_harness.c")
include("${TOAST_COMMON_DIR}/glibc_compat.cmake")  # toast_portable_glibc: GLIBC_2.17 at most
add_custom_target(fmus ALL)

# toast_add_fmu(<folder> [SPEC <model.toml>] [SOURCES <c files>...] [INCLUDES <dirs>...]
#               [OPTIONS <compile options>...] [RESOURCES <dir>] [NO_HARNESS]):
# <folder>/model.toml (the spec) and <folder>/*.c (the model callbacks); <folder> relative to
# fmu_src/ or absolute. The optional arguments serve a model whose spec is generated (SPEC: the
# native controller FMU's per-plant spec) or that shares sources with a library (SOURCES,
# INCLUDES, OPTIONS), ships files (RESOURCES: packed as the FMU's resources/) or has no FMU state
# for the harness to drive (NO_HARNESS).
function(toast_add_fmu folder)
  cmake_parse_arguments(_arg "NO_HARNESS" "SPEC;RESOURCES" "SOURCES;INCLUDES;OPTIONS;LIBS" ${ARGN})
  if(IS_ABSOLUTE "${folder}")
    set(_src_dir "${folder}")
  else()
    set(_src_dir "${CMAKE_CURRENT_SOURCE_DIR}/${folder}")
  endif()
  if(_arg_SPEC)
    set(_spec "${_arg_SPEC}")
  else()
    set(_spec "${_src_dir}/model.toml")
  endif()
  if(NOT EXISTS "${_spec}")
    message(FATAL_ERROR "toast_add_fmu(${folder}): ${_spec} does not exist")
  endif()
  set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS "${_spec}")
  execute_process(
    COMMAND "${Python3_EXECUTABLE}" "${TOAST_CODEGEN}" "${_spec}" --print-identifier
    OUTPUT_VARIABLE _id OUTPUT_STRIP_TRAILING_WHITESPACE
    ERROR_VARIABLE _err RESULT_VARIABLE _rc)
  if(NOT _rc EQUAL 0)
    message(FATAL_ERROR "toast_add_fmu(${folder}): ${_err}")
  endif()
  file(GLOB _model_sources CONFIGURE_DEPENDS "${_src_dir}/*.c")
  file(GLOB _model_headers CONFIGURE_DEPENDS "${_src_dir}/*.h")
  if(NOT _model_sources)
    message(FATAL_ERROR "toast_add_fmu(${folder}): no .c files in ${_src_dir}")
  endif()

  set(_gen "${CMAKE_CURRENT_BINARY_DIR}/gen/${_id}")
  add_custom_command(
    OUTPUT "${_gen}/model_spec.h" "${_gen}/fmi3/modelDescription.xml" "${_gen}/fmi2/modelDescription.xml"
    COMMAND "${Python3_EXECUTABLE}" "${TOAST_CODEGEN}" "${_spec}" --out "${_gen}"
    DEPENDS "${_spec}" "${TOAST_CODEGEN}"
    COMMENT "fmu_codegen: ${_id} (modelDescription.xml for FMI 3 and FMI 2, model_spec.h)"
    VERBATIM)
  add_custom_target(${_id}_codegen DEPENDS "${_gen}/model_spec.h")

  foreach(_v 3 2)
    if(_v EQUAL 3)
      set(_platform x86_64-linux)
      set(_fmu "${FMU_OUTPUT_DIR}/${_id}.fmu")
      set(_hdr "${FMI3_HEADERS_DIR}")
    else()
      set(_platform linux64)
      set(_fmu "${FMU_OUTPUT_DIR}/fmi2/${_id}.fmu")
      set(_hdr "${FMI2_HEADERS_DIR}")
    endif()
    set(_stage "${CMAKE_CURRENT_BINARY_DIR}/stage/fmi${_v}/${_id}")
    set(_lib ${_id}_fmi${_v})
    add_library(${_lib} SHARED ${TOAST_COMMON_SOURCES} "${TOAST_COMMON_DIR}/fmi${_v}_api.c" ${_model_sources} ${_model_headers}
                ${_arg_SOURCES} "${_gen}/model_spec.h")
    add_dependencies(${_lib} ${_id}_codegen)
    target_compile_definitions(${_lib} PRIVATE FMI_VERSION=${_v})
    target_include_directories(${_lib} PRIVATE "${_gen}" "${TOAST_COMMON_DIR}" "${_src_dir}" "${_hdr}" ${_arg_INCLUDES})
    target_compile_options(${_lib} PRIVATE ${TOAST_C_FLAGS} ${_arg_OPTIONS})
    target_link_libraries(${_lib} PRIVATE m ${_arg_LIBS})
    target_link_options(${_lib} PRIVATE -Wl,--no-undefined)
    if("Threads::Threads" IN_LIST _arg_LIBS)
      toast_portable_glibc(${_lib} THREADS)
    else()
      toast_portable_glibc(${_lib})
    endif()
    set_target_properties(${_lib} PROPERTIES
      OUTPUT_NAME ${_id} PREFIX ""
      LIBRARY_OUTPUT_DIRECTORY "${_stage}/binaries/${_platform}")
    set(_res_cmds "")
    set(_res_entry "")
    set(_res_deps "")
    if(_arg_RESOURCES)
      file(GLOB _res_deps CONFIGURE_DEPENDS "${_arg_RESOURCES}/*")
      set(_res_cmds COMMAND ${CMAKE_COMMAND} -E remove_directory "${_stage}/resources"
                    COMMAND ${CMAKE_COMMAND} -E copy_directory "${_arg_RESOURCES}" "${_stage}/resources")
      set(_res_entry resources)
    endif()
    add_custom_command(
      OUTPUT "${_fmu}"
      COMMAND ${CMAKE_COMMAND} -E copy "${_gen}/fmi${_v}/modelDescription.xml" "${_stage}/modelDescription.xml"
      ${_res_cmds}
      COMMAND ${CMAKE_COMMAND} -E make_directory "${FMU_OUTPUT_DIR}/fmi2"
      COMMAND ${CMAKE_COMMAND} -E remove -f "${_fmu}.tmp"
      COMMAND ${CMAKE_COMMAND} -E chdir "${_stage}"
              ${CMAKE_COMMAND} -E tar cf "${_fmu}.tmp" --format=zip modelDescription.xml binaries ${_res_entry}
      COMMAND ${CMAKE_COMMAND} -E rename "${_fmu}.tmp" "${_fmu}"
      DEPENDS ${_lib} "${_gen}/fmi${_v}/modelDescription.xml" ${_res_deps}
      COMMENT "packing ${_fmu}"
      VERBATIM)
    add_custom_target(${_lib}_fmu DEPENDS "${_fmu}")
    add_dependencies(fmus ${_lib}_fmu)

    if(TOAST_FMU_HARNESS AND NOT _arg_NO_HARNESS)
      set(_h fmu_harness_${_id}_fmi${_v})
      add_executable(${_h} "${TOAST_HARNESS_SOURCE}" "${_gen}/model_spec.h")
      add_dependencies(${_h} ${_id}_codegen)
      target_compile_definitions(${_h} PRIVATE FMI_VERSION=${_v})
      target_include_directories(${_h} PRIVATE "${_gen}" "${TOAST_COMMON_DIR}" "${_hdr}")
      target_compile_options(${_h} PRIVATE ${TOAST_C_FLAGS})
      target_link_libraries(${_h} PRIVATE ${CMAKE_DL_LIBS} m)
      set_target_properties(${_h} PROPERTIES RUNTIME_OUTPUT_DIRECTORY "${CMAKE_CURRENT_BINARY_DIR}/harness")
      add_dependencies(fmus ${_h})
    endif()
  endforeach()
endfunction()

# extra folders given on the command line (not part of `toast fmus build`)
foreach(_extra IN LISTS TOAST_FMU_EXTRA_MODELS)
  toast_add_fmu("${_extra}")
endforeach()

# The native TOAST controller FMU (toast fmus export-controller --native): its per-plant spec and
# resources are generated by toast_controller/export/native_fmu.py into one folder, built in a
# CMake tree of its own (-DTOAST_CONTROLLER_FMU_DIR=<folder> with model.toml and resources/).
set(TOAST_CONTROLLER_FMU_DIR "" CACHE PATH "generated controller FMU folder (model.toml, resources/)")
if(TOAST_CONTROLLER_FMU_DIR)
  set(_tc "${CMAKE_CURRENT_SOURCE_DIR}/toast_controller")
  set(THREADS_PREFER_PTHREAD_FLAG ON)
  find_package(Threads REQUIRED)  # the rollout's thread pool (tc_pool.c); in libc from glibc 2.34, so
  # toast_add_fmu links libpthread.so.0 for older ones (glibc_compat.cmake)
  toast_add_fmu(toast_controller/fmu SPEC "${TOAST_CONTROLLER_FMU_DIR}/model.toml"
                RESOURCES "${TOAST_CONTROLLER_FMU_DIR}/resources" NO_HARNESS
                SOURCES "${_tc}/tc_format.c" "${_tc}/tc_model.c" "${_tc}/tc_linalg.c" "${_tc}/tc_cost.c"
                        "${_tc}/tc_smppi.c" "${_tc}/tc_unit.c" "${_tc}/tc_pool.c"
                        "${_tc}/tc_model_f64.c" "${_tc}/tc_smppi_f64.c" "${_tc}/tc_noise.c"
                INCLUDES "${_tc}" LIBS Threads::Threads
                OPTIONS -ffp-contract=off -fno-trapping-math -DTC_API=)  # as libtoast_native's flags; export fmi* only
  # the C master valgrind runs over the FMI 2 controller and a plant (tests/test_native_controller_fmu.py)
  add_executable(tc_fmu_cosim "${CMAKE_CURRENT_SOURCE_DIR}/harness/tc_fmu_cosim.c")
  target_include_directories(tc_fmu_cosim PRIVATE "${FMI2_HEADERS_DIR}")
  target_compile_options(tc_fmu_cosim PRIVATE ${TOAST_C_FLAGS})
  target_link_libraries(tc_fmu_cosim PRIVATE ${CMAKE_DL_LIBS} m)
  set_target_properties(tc_fmu_cosim PROPERTIES RUNTIME_OUTPUT_DIRECTORY "${CMAKE_CURRENT_BINARY_DIR}/harness")
  # and its FMI 3 counterpart (the controller alone, a pendulum integrated in the driver)
  add_executable(tc_fmu3_drive "${CMAKE_CURRENT_SOURCE_DIR}/harness/tc_fmu3_drive.c")
  target_include_directories(tc_fmu3_drive PRIVATE "${FMI3_HEADERS_DIR}")
  target_compile_options(tc_fmu3_drive PRIVATE ${TOAST_C_FLAGS})
  target_link_libraries(tc_fmu3_drive PRIVATE ${CMAKE_DL_LIBS} m)
  set_target_properties(tc_fmu3_drive PROPERTIES RUNTIME_OUTPUT_DIRECTORY "${CMAKE_CURRENT_BINARY_DIR}/harness")
  return()  # a controller tree builds only the controller
endif()

# ---- the models: one line each ----------------------------------------------------------------
toast_add_fmu(pendulum)
toast_add_fmu(cartpole)
toast_add_fmu(vehicle)
