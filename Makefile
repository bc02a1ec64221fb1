# The two entry points are `make demo` (train + evaluate the default cartpole) and `make test`.
CACHE ?= $(HOME)/.cache/gruppo
# GPU=1 fetches and links the CUDA 13.0 libtorch instead of the CPU one (about 3.6 GB).
GPU ?= 0
ifeq ($(GPU),1)
export LIBTORCH := $(CACHE)/libtorch-2.13.0-cu130
export GRUPPO_CUDA := 1
# Its own target dir: switching LIBTORCH in one dir rebuilds tch and gruppo each time.
CARGO_TARGET_DIR ?= target/cuda
else
export LIBTORCH := $(CACHE)/libtorch-2.13.0
endif
export MUJOCO_DYNAMIC_LINK_DIR := $(CACHE)/mujoco-3.17.0
export GRUPPO_CACHE := $(CACHE)
CARGO ?= cargo
CARGO_TARGET_DIR ?= target
export CARGO_TARGET_DIR
BIN := $(CARGO_TARGET_DIR)/release/gruppo
# MPI=1 installs OpenMPI (`make deps MPI=1`) and builds with the `mpi` feature. Once it is
# installed, the default is on, so `make test` includes the 2-rank tests; MPI=0 turns it off.
MPI ?= $(if $(wildcard $(CACHE)/mpi),1,0)
FEATURES := $(if $(filter 1,$(MPI)),--features mpi,)
DEMO_RUN ?= runs/demo-cartpole

.PHONY: deps build demo test test-debug lint env clean-deps

deps:
	@./.ci/fetch-deps
ifeq ($(MPI),1)
	@./.ci/install-mpi
endif

build: deps
	$(CARGO) build --release --locked $(FEATURES)

demo: build
	$(BIN) train --task cartpole -o $(DEMO_RUN) --force
	$(BIN) eval --run $(DEMO_RUN) --json

test: deps
	$(CARGO) test --release --locked $(FEATURES)

# The suite in a debug build, whose integer overflow checks release builds leave out. Not
# part of CI: its cold build takes about 8 minutes more.
test-debug: deps
	$(CARGO) test --locked $(FEATURES)

lint: deps
	$(CARGO) fmt --check
	$(CARGO) clippy --release --locked --all-targets $(FEATURES) -- -D warnings

# `eval $(make -s env)` sets up a shell for plain cargo commands.
env:
	@echo export LIBTORCH=$(LIBTORCH) MUJOCO_DYNAMIC_LINK_DIR=$(MUJOCO_DYNAMIC_LINK_DIR)

clean-deps:
	rm -rf $(CACHE)
