# Two commands set everything up on a fresh machine:
#   make demo   creates .venv, installs adaptid (building its C core), reproduces the paper's Section IV into results/
#   make test   creates .venv, installs adaptid and its test tools, then runs every test:
#               the C core's own tests (ctest) in double, in float and under AddressSanitizer and
#               UndefinedBehaviorSanitizer, a valgrind memcheck, the same tests cross-built for an
#               Arm Cortex-M4F and run under QEMU (test-embedded; skipped, with the reason, when
#               arm-none-eabi-gcc or qemu-system-arm is missing), and the Python test suite
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
BUILD  := build
VECTORS := $(CURDIR)/$(BUILD)/vectors

.PHONY: demo test test-c test-embedded test-embedded-if-available test-python fuzz bench embedded-footprint clean

$(STAMP): pyproject.toml CMakeLists.txt core/CMakeLists.txt core/src/adaptid.c core/include/adaptid/adaptid.h src/adaptid/observer/_core.c
	$(PYTHON) -c 'import sys; sys.exit("adaptid needs Python >= 3.11, found " + sys.version.split()[0]) if sys.version_info < (3, 11) else None'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,fleet]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/adaptid reproduce all --out results

test: test-c test-embedded-if-available test-python

# the cross-build: Debian's gcc-arm-none-eabi, libnewlib-arm-none-eabi and qemu-system-arm
EMBEDDED_TOOLS := $(shell command -v arm-none-eabi-gcc >/dev/null 2>&1 && command -v qemu-system-arm >/dev/null 2>&1 && test -d /usr/lib/arm-none-eabi/newlib && echo yes)

$(VECTORS)/index.txt: $(STAMP) tests/vectors/generate.py src/adaptid/observer/reference.py
	$(BIN)/python tests/vectors/generate.py $(VECTORS)

test-c: $(STAMP) $(VECTORS)/index.txt
	cmake -S core -B $(BUILD)/core -DADAPTID_VECTORS=$(VECTORS) > /dev/null
	cmake --build $(BUILD)/core
	ctest --test-dir $(BUILD)/core --output-on-failure
	cmake -S core -B $(BUILD)/core-float -DADAPTID_FLOAT=ON -DADAPTID_VECTORS=$(VECTORS) > /dev/null
	cmake --build $(BUILD)/core-float
	ctest --test-dir $(BUILD)/core-float --output-on-failure
	cmake -S core -B $(BUILD)/core-sanitize -DADAPTID_SANITIZE=ON -DCMAKE_BUILD_TYPE=Debug -DADAPTID_VECTORS=$(VECTORS) > /dev/null
	cmake --build $(BUILD)/core-sanitize
	ctest --test-dir $(BUILD)/core-sanitize --output-on-failure
	valgrind --quiet --error-exitcode=1 --leak-check=full --errors-for-leak-kinds=all $(BUILD)/core/test_unit
	valgrind --quiet --error-exitcode=1 --leak-check=full --errors-for-leak-kinds=all $(BUILD)/core/test_vectors $(VECTORS)

# the core in float for a Cortex-M4F (-mfpu=fpv4-sp-d16 -mfloat-abi=hard, newlib), its unit, fuzz and
# vector tests run on QEMU's mps2-an386 through semihosting (core/embedded/), and a check that the
# core's object calls nothing but libm and memcpy/memset (no heap, no I/O); then the same in double
# (soft-float on the M4F) against the vectors at the double tolerance
test-embedded: $(VECTORS)/index.txt
	@test -n "$(EMBEDDED_TOOLS)" || { echo "test-embedded: needs arm-none-eabi-gcc, newlib and qemu-system-arm (apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm)"; exit 1; }
	cmake -S core -B $(BUILD)/core-m4f -DCMAKE_TOOLCHAIN_FILE=$(CURDIR)/core/embedded/cortex-m4f.cmake -DADAPTID_FLOAT=ON -DADAPTID_VECTORS=$(VECTORS) > /dev/null
	cmake --build $(BUILD)/core-m4f
	ctest --test-dir $(BUILD)/core-m4f --output-on-failure -j 2
	cmake -S core -B $(BUILD)/core-m4-double -DCMAKE_TOOLCHAIN_FILE=$(CURDIR)/core/embedded/cortex-m4f.cmake -DADAPTID_FLOAT=OFF -DADAPTID_VECTORS=$(VECTORS) > /dev/null
	cmake --build $(BUILD)/core-m4-double
	ctest --test-dir $(BUILD)/core-m4-double --output-on-failure -R 'vectors|no_heap'

test-embedded-if-available:
ifeq ($(EMBEDDED_TOOLS),yes)
	$(MAKE) test-embedded
else
	@echo "test-embedded: SKIPPED: arm-none-eabi-gcc, newlib or qemu-system-arm not found; install them with apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm (.ci/run does)"
endif

test-python: $(STAMP) $(VECTORS)/index.txt
	ADAPTID_VECTORS=$(VECTORS) $(BIN)/python -m pytest -q

# a longer run of the fuzzers of tests/test_fuzz_cases.py (configurations; recordings, state files,
# estimates.json): FUZZ_SECONDS each, a new seed with FUZZ_SEED
FUZZ_SECONDS ?= 600
FUZZ_SEED ?= 1
fuzz: $(STAMP)
	ADAPTID_FUZZ_SECONDS=$(FUZZ_SECONDS) ADAPTID_FUZZ_SEED=$(FUZZ_SEED) $(BIN)/python -m pytest -q -s tests/test_fuzz_cases.py -k fuzzer

bench: $(STAMP)
	$(BIN)/python benchmarks/run.py --write docs/performance.md

clean:
	rm -rf $(VENV) results $(BUILD) src/*.egg-info
