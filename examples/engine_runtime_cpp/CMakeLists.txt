# The C++ reference runtime (runtime.cpp) over MuJoCo's and ONNX Runtime's C APIs.
#
#   cmake -S examples/engine_runtime_cpp -B build -DONNXRUNTIME_INCLUDE_DIR=/path/to/onnxruntime/include
#   cmake --build build
#   build/runtime policy.json --check vectors.json
#
# Where each piece comes from (README.md says more):
#   MuJoCo headers and library: the `mujoco` Python wheel (MUJOCO_DIR, found from PYTHON).
#   ONNX Runtime library: the `onnxruntime` Python wheel (ONNXRUNTIME_LIBRARY, found from PYTHON).
#   ONNX Runtime header onnxruntime_c_api.h: NOT in the wheel; ONNXRUNTIME_INCLUDE_DIR (the cache
#   variable, else the environment variable of that name, else third_party/onnxruntime/include
#   here, /usr/local/include/onnxruntime, /usr/include/onnxruntime).
cmake_minimum_required(VERSION 3.16)
project(physanim_engine_runtime_cpp LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

# ----- the Python whose wheels supply the libraries -----
find_program(PYTHON NAMES python3 python DOC "Python with the mujoco and onnxruntime wheels installed")

# The package folder of a wheel, without importing it (find_spec only locates the package).
function(wheel_folder module out)
  if(NOT PYTHON)
    message(FATAL_ERROR "No Python found to locate the ${module} wheel: set -DPYTHON=/path/to/python (one with the wheel)"
                        " or the library paths")
  endif()
  execute_process(
    COMMAND "${PYTHON}" -c
            "import importlib.util, os; s = importlib.util.find_spec('${module}'); print(os.path.dirname(s.origin) if s else '')"
    OUTPUT_VARIABLE folder OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE rc)
  if(NOT rc EQUAL 0 OR folder STREQUAL "")
    message(FATAL_ERROR "${PYTHON} has no ${module} package: pip install ${module}, or set -DPYTHON to a Python that has it")
  endif()
  set(${out} "${folder}" PARENT_SCOPE)
endfunction()

# The first file matching the glob patterns, cached as `var` (a clear error when none does).
function(first_library var doc)
  file(GLOB libs ${ARGN})
  list(SORT libs)
  list(LENGTH libs n)
  if(n EQUAL 0)
    message(FATAL_ERROR "No library matches ${ARGN}: set -D${var}=/path/to/the/library")
  endif()
  list(GET libs 0 first)
  set(${var} "${first}" CACHE FILEPATH "${doc}" FORCE)
endfunction()

# ----- MuJoCo: headers and shared library from the mujoco wheel -----
set(MUJOCO_DIR "" CACHE PATH "The mujoco wheel's package folder (holds include/mujoco/*.h and libmujoco.so.*)")
if(NOT MUJOCO_DIR)
  wheel_folder(mujoco found)
  set(MUJOCO_DIR "${found}" CACHE PATH "The mujoco wheel's package folder" FORCE)
endif()
set(MUJOCO_INCLUDE_DIR "${MUJOCO_DIR}/include" CACHE PATH "The folder holding mujoco/mujoco.h")
if(NOT EXISTS "${MUJOCO_INCLUDE_DIR}/mujoco/mujoco.h")
  message(FATAL_ERROR "mujoco/mujoco.h not found in ${MUJOCO_INCLUDE_DIR} (MUJOCO_INCLUDE_DIR)")
endif()
if(NOT MUJOCO_LIBRARY)
  first_library(MUJOCO_LIBRARY "MuJoCo's shared library" "${MUJOCO_DIR}/libmujoco.so*" "${MUJOCO_DIR}/libmujoco*.dylib")
endif()

# ----- ONNX Runtime: shared library from the onnxruntime wheel, header from elsewhere -----
if(NOT ONNXRUNTIME_LIBRARY)
  wheel_folder(onnxruntime found)
  first_library(ONNXRUNTIME_LIBRARY "ONNX Runtime's shared library" "${found}/capi/libonnxruntime.so.*" "${found}/capi/libonnxruntime.*.dylib")
endif()

if(NOT ONNXRUNTIME_INCLUDE_DIR AND DEFINED ENV{ONNXRUNTIME_INCLUDE_DIR})
  set(ONNXRUNTIME_INCLUDE_DIR "$ENV{ONNXRUNTIME_INCLUDE_DIR}" CACHE PATH "The folder holding onnxruntime_c_api.h")
endif()
find_path(ONNXRUNTIME_INCLUDE_DIR onnxruntime_c_api.h
  PATHS "${CMAKE_CURRENT_SOURCE_DIR}/third_party/onnxruntime/include" /usr/local/include/onnxruntime /usr/include/onnxruntime
  NO_DEFAULT_PATH
  DOC "The folder holding onnxruntime_c_api.h (the include/ folder of the onnxruntime release archive)")
if(ONNXRUNTIME_INCLUDE_DIR AND NOT EXISTS "${ONNXRUNTIME_INCLUDE_DIR}/onnxruntime_c_api.h")
  message(FATAL_ERROR "onnxruntime_c_api.h is not in ${ONNXRUNTIME_INCLUDE_DIR} (ONNXRUNTIME_INCLUDE_DIR)")
elseif(NOT ONNXRUNTIME_INCLUDE_DIR)
  message(FATAL_ERROR "onnxruntime_c_api.h not found: the onnxruntime wheel ships no headers; set ONNXRUNTIME_INCLUDE_DIR "
                      "to the include/ folder of the onnxruntime release archive of the wheel's version (see README.md)")
endif()

# The library's file name in the wheel (libonnxruntime.so.1.32.0) is not its SONAME
# (libonnxruntime.so.1), which is what the loader looks for: a link by that name, in the build
# folder, lets the rpath find it without LD_LIBRARY_PATH or a change to the wheel.
get_filename_component(ort_real "${ONNXRUNTIME_LIBRARY}" REALPATH)
get_filename_component(ort_name "${ort_real}" NAME)
get_filename_component(ort_dir "${ort_real}" DIRECTORY)
set(ort_rpath "${ort_dir}")
if(ort_name MATCHES "^(libonnxruntime\\.so\\.[0-9]+)\\.[0-9]")
  set(ort_rpath "${CMAKE_BINARY_DIR}/onnxruntime_soname")
  file(MAKE_DIRECTORY "${ort_rpath}")
  file(CREATE_LINK "${ort_real}" "${ort_rpath}/${CMAKE_MATCH_1}" SYMBOLIC)
endif()

# The header's ORT_API_VERSION is the C API version the runtime asks for; ONNX Runtime 1.N
# offers versions 1..N, so a header newer than the library would make the runtime refuse to start.
file(STRINGS "${ONNXRUNTIME_INCLUDE_DIR}/onnxruntime_c_api.h" api_line REGEX "^#define ORT_API_VERSION [0-9]+")
string(REGEX MATCH "[0-9]+$" ort_header_api "${api_line}")
if(ort_name MATCHES "\\.so\\.1\\.([0-9]+)\\." AND ort_header_api GREATER CMAKE_MATCH_1)
  message(WARNING "onnxruntime_c_api.h declares C API version ${ort_header_api}, newer than ${ort_name} offers: "
                  "use the header of the library's release")
endif()
message(STATUS "MuJoCo: ${MUJOCO_LIBRARY} (headers ${MUJOCO_INCLUDE_DIR})")
message(STATUS "ONNX Runtime: ${ort_real} (headers ${ONNXRUNTIME_INCLUDE_DIR}, C API version ${ort_header_api})")

get_filename_component(mujoco_dir "${MUJOCO_LIBRARY}" DIRECTORY)
add_executable(runtime runtime.cpp json.h sha256.h)
target_include_directories(runtime PRIVATE "${MUJOCO_INCLUDE_DIR}" "${ONNXRUNTIME_INCLUDE_DIR}")
target_link_libraries(runtime PRIVATE "${MUJOCO_LIBRARY}" "${ort_real}")
# No fused multiply-adds: the float32 smoothing and targets must round as numpy's do.
target_compile_options(runtime PRIVATE "$<$<CXX_COMPILER_ID:GNU,Clang,AppleClang>:-ffp-contract=off;-Wall;-Wextra>")
set_target_properties(runtime PROPERTIES BUILD_RPATH "${ort_rpath};${mujoco_dir}" INSTALL_RPATH "${ort_rpath};${mujoco_dir}")
