# trajcal — top-level entry points. Each target installs missing Debian packages and builds
# first, so a fresh clone on a fresh Debian 12 machine needs nothing else.
#   make demo    build, then run the main job on the bundled default robot (medarm): the
#                plan-job batch examples/jobs/demo.yaml, results under ./out/demo
#   make test    build, then run the whole GoogleTest suite through ctest
#   make bench   build, then run the benchmarks (ours beside KDL, with ratios)
BUILD_DIR  ?= build
BUILD_TYPE ?= Release
JOBS       ?= 2
SHARED_DIR ?= $(abspath ../shared)
CMAKE_ARGS ?=
TRAJCAL     = $(BUILD_DIR)/bin/trajcal

.PHONY: all deps build demo test bench sanitize format clean

all: build

deps:
	@scripts/install-deps

build: deps
	cmake -S . -B $(BUILD_DIR) -DCMAKE_BUILD_TYPE=$(BUILD_TYPE) -DTRAJCAL_SHARED_DIR=$(SHARED_DIR) $(CMAKE_ARGS)
	cmake --build $(BUILD_DIR) -j$(JOBS)

demo: build
	$(TRAJCAL) info --robot medarm
	$(TRAJCAL) fk --robot medarm --q ready
	$(TRAJCAL) ik --robot medarm --object "0.40 0 0.75 0 1 0 0" \
	  --grasp-left "0 0.2 0.05 1 0 0 0" --grasp-right "0 -0.2 0.05 1 0 0 0"
	$(TRAJCAL) traj --robot seed-arm --space cartesian --seed "0.2 0.5 0.1 0.9 0.1 0.6 0" \
	  --waypoints examples/trajectories/seed_arm_sinusoid.csv --vmax 0.05 --amax 0.5 --jmax 5 \
	  --out $(BUILD_DIR)/demo_sinusoid.csv
	$(TRAJCAL) batch examples/jobs/demo.yaml --out out/demo --threads 2

test: build
	cd $(BUILD_DIR) && ctest --output-on-failure -j$(JOBS)

BENCH_SAMPLES ?= 10000
EXECUTOR_BENCH_SECONDS ?= 60
BAXTER = $(SHARED_DIR)/robots/baxter/baxter.urdf
YUMI   = $(SHARED_DIR)/robots/yumi/yumi.urdf
BAXTER_SPHERES = $(SHARED_DIR)/robots/baxter/baxter_spherized.urdf
BAXTER_SRDF    = $(SHARED_DIR)/robots/baxter/baxter.srdf
MBM_PROBLEMS   = $(SHARED_DIR)/benchmarks/mbm-baxter/problems.tar.bz2
MBM_LIMIT     ?= 60
MBM            = $(TRAJCAL) mbm --robot $(BAXTER_SPHERES) --srdf $(BAXTER_SRDF) $(MBM_PROBLEMS)

bench: build
	$(BUILD_DIR)/benches/bench_kinematics
	$(BUILD_DIR)/benches/bench_trajectory
	$(TRAJCAL) ik-bench --robot seed-arm --samples $(BENCH_SAMPLES)
	$(TRAJCAL) ik-bench --robot seed-arm --samples $(BENCH_SAMPLES) --seed-mode random
	@if [ -f $(BAXTER) ]; then \
	  $(TRAJCAL) ik-bench --robot $(BAXTER) --chain base:left_hand --samples $(BENCH_SAMPLES) && \
	  $(TRAJCAL) ik-bench --robot $(BAXTER) --chain base:left_hand --samples $(BENCH_SAMPLES) --seed-mode random; \
	else echo "bench: $(BAXTER) not found; skipping Baxter"; fi
	@if [ -f $(YUMI) ]; then \
	  $(TRAJCAL) ik-bench --robot $(YUMI) --chain yumi_body:yumi_link_7_r --samples $(BENCH_SAMPLES) && \
	  $(TRAJCAL) ik-bench --robot $(YUMI) --chain yumi_body:yumi_link_7_r --samples $(BENCH_SAMPLES) --seed-mode random; \
	else echo "bench: $(YUMI) not found; skipping YuMi"; fi
	$(TRAJCAL) ik-bench --robot medarm --dual --samples 1000 --solvers ceres,ipopt
	$(BUILD_DIR)/benches/bench_pcr
	$(TRAJCAL) pcr track --robot pcr --traj all --controller cc,pid,model --log $(BUILD_DIR)/pcr_logs
	$(BUILD_DIR)/benches/bench_observer
	$(TRAJCAL) observe examples/scenarios/two_link_collision.yaml
	$(BUILD_DIR)/benches/bench_collision
	@if [ -f $(MBM_PROBLEMS) ]; then \
	  $(MBM) --no-baseline --smooth && \
	  $(MBM) --no-baseline --no-decompose && \
	  $(MBM) --limit $(MBM_LIMIT) && \
	  $(MBM) --limit $(MBM_LIMIT) --baseline-range 0.5; \
	else echo "bench: $(MBM_PROBLEMS) not found; skipping MotionBenchMaker"; fi
	$(BUILD_DIR)/benches/bench_learned_fk
	$(BUILD_DIR)/benches/bench_executor $(EXECUTOR_BENCH_SECONDS)
	$(BUILD_DIR)/benches/bench_pcr_executor circle paced
	$(TRAJCAL) calibrate arm --robot seed-arm --data examples/calibration/seed_arm_tracker.csv --out $(BUILD_DIR)/calibration/arm
	$(TRAJCAL) calibrate tendons --robot pcr --logs examples/pcr_logs --model rod --out $(BUILD_DIR)/calibration/tendons

# AddressSanitizer + UBSan build and test run in its own folder.
sanitize:
	$(MAKE) test BUILD_DIR=build-asan BUILD_TYPE=RelWithDebInfo CMAKE_ARGS="-DTRAJCAL_SANITIZE=ON -DTRAJCAL_BUILD_BENCHES=OFF"

format:
	git ls-files '*.cpp' '*.hpp' | xargs clang-format -i

clean:
	rm -rf $(BUILD_DIR) build-asan
