# fusemap encoder board firmware (STM32F407 Discovery).
#   Host build (default): model, hardware layer against fake registers, and unit tests under CTest.
#     cmake -S firmware -B build/host && cmake --build build/host && ctest --test-dir build/host
#   Cross build: .elf, .bin and section sizes.
#     cmake -S firmware -B build/arm -DCMAKE_TOOLCHAIN_FILE=firmware/cmake/arm-none-eabi-toolchain.cmake
cmake_minimum_required(VERSION 3.20)
project(fusemap_encoder_firmware C)

set(CMAKE_C_STANDARD 11)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE MinSizeRel)
endif()

set(WARNINGS -Wall -Wextra -Wpedantic -Wshadow -Wstrict-prototypes -Wmissing-prototypes -Werror)

set(MODEL_SOURCES
  src/model/counter.c src/model/sampler.c src/model/tx_queue.c src/model/protocol.c src/model/line_reader.c)
set(HW_SOURCES src/hw/encoder_hw.c src/hw/uart_hw.c src/hw/gpio_hw.c src/hw/clock_hw.c)
set(APP_SOURCES src/app/conductor.c)
set(INCLUDES src/model src/hw src/app src/board)

if(CMAKE_CROSSCOMPILING)
  set(LINKER_SCRIPT ${CMAKE_CURRENT_SOURCE_DIR}/src/startup/stm32f4.ld)
  function(add_firmware name board_source)
    add_executable(${name}.elf ${MODEL_SOURCES} ${HW_SOURCES} ${APP_SOURCES} src/app/main.c
                   ${board_source} src/startup/startup_stm32f4.c src/startup/syscalls.c)
    target_include_directories(${name}.elf PRIVATE ${INCLUDES})
    target_compile_options(${name}.elf PRIVATE ${WARNINGS})
    target_link_options(${name}.elf PRIVATE -T${LINKER_SCRIPT} -Wl,-Map=${name}.map)
    set_target_properties(${name}.elf PROPERTIES LINK_DEPENDS ${LINKER_SCRIPT})
    add_custom_command(TARGET ${name}.elf POST_BUILD
      COMMAND ${CMAKE_OBJCOPY} -O binary ${name}.elf ${name}.bin
      COMMAND ${CMAKE_SIZE} ${name}.elf
      COMMENT "${name}: .bin and section sizes")
  endfunction()
  add_firmware(fusemap-encoder src/board/board_discovery.c)
  add_firmware(fusemap-encoder-qemu src/board/board_qemu.c)
else()
  enable_testing()
  add_library(firmware_core STATIC ${MODEL_SOURCES} ${HW_SOURCES} ${APP_SOURCES})
  target_include_directories(firmware_core PUBLIC ${INCLUDES} tests)
  target_compile_options(firmware_core PRIVATE ${WARNINGS})

  set(VECTORS ${CMAKE_CURRENT_SOURCE_DIR}/protocol/vectors.txt)
  foreach(test counter sampler tx_queue line_reader protocol encoder_hw uart_hw gpio_hw clock_hw conductor)
    add_executable(test_${test} tests/test_${test}.c)
    target_link_libraries(test_${test} PRIVATE firmware_core)
    target_compile_options(test_${test} PRIVATE ${WARNINGS})
    add_test(NAME ${test} COMMAND test_${test} ${VECTORS})
  endforeach()
endif()
