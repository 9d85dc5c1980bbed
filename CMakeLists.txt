# Build of the Python package's private extension adaptid._core (scikit-build-core).
# The C core itself builds alone from core/ (see core/CMakeLists.txt).
cmake_minimum_required(VERSION 3.15...3.30)
project(${SKBUILD_PROJECT_NAME} LANGUAGES C)

set(ADAPTID_BUILD_TESTS OFF CACHE BOOL "" FORCE)
set(ADAPTID_FLOAT OFF CACHE BOOL "" FORCE) # the binding moves float64 buffers
add_subdirectory(core)

find_package(Python COMPONENTS Interpreter Development.Module REQUIRED)
Python_add_library(_core MODULE src/adaptid/observer/_core.c WITH_SOABI)
target_link_libraries(_core PRIVATE adaptid_core)
install(TARGETS _core DESTINATION adaptid/observer)
# the core's sources, for `adaptid codegen` (outputs/codegen.py copies them into a generated project)
install(FILES core/src/adaptid.c core/include/adaptid/adaptid.h DESTINATION adaptid/observer/csrc)
