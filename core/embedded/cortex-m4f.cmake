# CMake toolchain for an Arm Cortex-M4F with Debian's arm-none-eabi-gcc and newlib; the test programs
# run on QEMU's mps2-an386 (qemu-run) with semihosting. Used by `make test-embedded`:
#   cmake -S core -B build/core-m4f -DCMAKE_TOOLCHAIN_FILE=core/embedded/cortex-m4f.cmake -DADAPTID_FLOAT=ON
set(CMAKE_SYSTEM_NAME Generic)
set(CMAKE_SYSTEM_PROCESSOR arm)
set(CMAKE_C_COMPILER arm-none-eabi-gcc)
set(CMAKE_TRY_COMPILE_TARGET_TYPE STATIC_LIBRARY)
set(ADAPTID_CPU_FLAGS "-mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard")
set(CMAKE_C_FLAGS_INIT "${ADAPTID_CPU_FLAGS} -ffunction-sections -fdata-sections")
set(CMAKE_EXE_LINKER_FLAGS_INIT "${ADAPTID_CPU_FLAGS} -nostartfiles -Wl,--gc-sections -T ${CMAKE_CURRENT_LIST_DIR}/mps2-an386.ld --specs=rdimon.specs")
set(CMAKE_CROSSCOMPILING_EMULATOR ${CMAKE_CURRENT_LIST_DIR}/qemu-run)
set(ADAPTID_TARGET_STARTUP ${CMAKE_CURRENT_LIST_DIR}/startup.c)
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
