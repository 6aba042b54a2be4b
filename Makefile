# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-ray fuzz lint bench bench-scale bench-replay bench-live bench-live-frames bench-fdd bench-track bench-bands bench-evidence readme node clean train-logs models experiments

$(STAMP): pyproject.toml constraints.txt
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch first, pinned to the CPU wheel on this machine's disk (never a CUDA build)
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -c constraints.txt -e '.[test,cluster,bench]'
	touch $(STAMP)

tests/ts/node_modules/.installed: tests/ts/package-lock.json
	cd tests/ts && npm ci --no-audit --no-fund --loglevel=error
	touch $@

node: tests/ts/node_modules/.installed

demo: $(STAMP)
	$(BIN)/det record --source sim --speed L2 --seed 0 -o logs/demo/session.mcap --force
	$(BIN)/det inject logs/demo/session.mcap --kind occlusion --interval 60:90 -o logs/demo/occlusion.mcap --force
	$(BIN)/det detect logs/demo/occlusion.mcap -o logs/demo/detected.mcap --force
	$(BIN)/det track logs/demo/detected.mcap -o logs/demo/tracked.mcap --force
	$(BIN)/det repair logs/demo/tracked.mcap --method spline --method fft --method fft-iterative --method linear --method smoothing-spline --method kalman --method gp --method diffusion --method regress --method csdi -o logs/demo/repaired.mcap --force
	$(BIN)/det replay logs/demo/repaired.mcap --target /angle/diffusion -o logs/demo/robot.mcap --force
	$(BIN)/det replay logs/demo/robot.mcap --target /imu/angle -o logs/demo/robot-gt.mcap --force
	$(BIN)/det info logs/demo/robot-gt.mcap
	$(BIN)/det report logs/demo/robot-gt.mcap -o logs/demo/report --force

# lint first (ruff, with the rules in pyproject.toml), then every test (the Node reader's among
# them: the `node` target installs its harness) but the Ray one (make test-ray)
test: $(STAMP) node lint
	$(BIN)/pytest -m "not cluster"

# the batch, the experiment and one log's spans on a local Ray instance (about 20 s of Ray's
# start-up and workers); .ci/run runs it after make test
test-ray: $(STAMP)
	$(BIN)/pytest -m cluster

# the malformed-input tests at full size: 10,000 cases through info, detect, track and repair
# (make test runs a small profile of them); .ci/run runs it after make test
fuzz: $(STAMP)
	DET_FUZZ=full $(BIN)/pytest tests/test_fuzz.py

lint: $(STAMP)
	$(BIN)/ruff check dettools tests benchmarks

# Every benchmark writes results/<name>.md (version, commit, date, command, machine, its table);
# `make readme` copies their tables into README.md.
readme: $(STAMP)
	$(BIN)/python benchmarks/readme.py

# one table of every speed benchmark, as ratios against references measured in the same run (results/bench.md)
bench: $(STAMP)
	$(BIN)/python benchmarks/bench.py

# detect and track over a synthetic one-hour 720p log (about 10 GB, 45 minutes on 2 cores):
# peak memory and frames/s beside a 5 s log's; MINUTES=5 for a shorter one
MINUTES ?= 60
bench-scale: $(STAMP)
	$(BIN)/python benchmarks/bench_scale.py --minutes $(MINUTES)

# the replay's tracking accuracy (RMSE, lag, gain per controller; about 3 minutes; results/replay.md)
bench-replay: $(STAMP)
	$(BIN)/python benchmarks/bench_replay.py

# det live's accuracy by lag on 80 fresh sim sessions against the offline kalman repair, its
# band's coverage and online FDD, and a paced 10-minute session for the latency (about 25
# minutes; results/live.md, results/live-lag.png)
bench-live: $(STAMP)
	$(BIN)/python benchmarks/bench_live.py

# det live --frames played live on a 90 s session with nine 1 s anomalies: the repaired frames'
# rate, latency and ArUco's reads of them, and what the frame models would cost per frame
# (about 4 minutes; results/live-frames.md, results/live-frames.png)
bench-live-frames: $(STAMP)
	$(BIN)/python benchmarks/bench_live_frames.py

# The DET paper's three experiments (Tables I-III, Fig. 3) on 55 fresh sim sessions, 5 per cell:
# reports/experiments/<name>/report.md with CSV, JSON and PNGs (about 10 minutes on 2 cores)
experiments: $(STAMP)
	$(BIN)/det experiment all --per-cell 5 --jobs 2 -o reports/experiments --force

# FDD accuracy on 70 sim logs: the set the defaults were chosen on, then a fresh one, then the
# fresh one through the realistic camera (the hard case; about 5 minutes each on 2 cores, the
# realistic one longer; logs cached in logs/bench/; results/fdd.md, fdd-12000.md, fdd-12000-realistic.md)
bench-fdd: $(STAMP)
	$(BIN)/python benchmarks/bench_fdd.py
	$(BIN)/python benchmarks/bench_fdd.py --seed-offset 12000
	$(BIN)/python benchmarks/bench_fdd.py --seed-offset 12000 --camera realistic

# tracking RMSE against the IMU on clean 720p sim sessions, ideal and realistic camera (docs/camera.md; results/track.md)
bench-track: $(STAMP)
	$(BIN)/python benchmarks/bench_track.py --per-speed 4 --seed 48000

# the calibrated bands' coverage and --method auto on 48 fresh logs, both evidence modes (results/bands.md)
bench-bands: $(STAMP)
	$(BIN)/python benchmarks/bench_bands.py --logs 48 --seed 38000 --jobs 2

# every method with and without the evidence inside the intervals, 96 fresh logs (results/evidence.md)
bench-evidence: $(STAMP)
	$(BIN)/python benchmarks/bench_evidence.py --per-cell 2 --seed 33000

# The shipped repair models (dettools/models/): 24 clean 5 s sim sessions, seeds 10000-10023
# (the benchmarks and tests use other seeds), then `det train`. About an hour on 2 cores.
TRAIN_SEEDS := $(shell seq 10000 10023)
train-logs: $(STAMP)
	mkdir -p logs/train
	for s in $(TRAIN_SEEDS); do [ -f logs/train/sim-$$s.mcap ] || \
	  $(BIN)/det record --source sim --seed $$s --speed L$$(( s % 4 + 1 )) --wander 90 --light-drift 0.1 -o logs/train/sim-$$s.mcap || exit 1; done

# The autoencoder first (shared by both frame models), then each model on its latents: first
# with the blend prior only (the paper's conditioning), then fine-tuned with the GP warp prior
# (docs/repair.md), then its decoder sharpened alone (--decoder-steps). Then the replay policy (PPO, simulation only: no logs).
models: train-logs
	$(BIN)/det train --logs 'logs/train/*.mcap' --ae-steps 1500 --steps 0 -o logs/train/autoencoder.safetensors --force
	$(BIN)/det train --logs 'logs/train/*.mcap' --init logs/train/autoencoder.safetensors --prior blend --steps 1500 -o logs/train/diffusion-blend.safetensors --force
	$(BIN)/det train --logs 'logs/train/*.mcap' --init logs/train/diffusion-blend.safetensors --keep-denoiser --prior gp --steps 4000 -o logs/train/diffusion-gp.safetensors --force
	$(BIN)/det train --logs 'logs/train/*.mcap' --init logs/train/diffusion-gp.safetensors --keep-denoiser --steps 0 --decoder-steps 4151 -o dettools/models/sim-diffusion.safetensors --force
	$(BIN)/det train --logs 'logs/train/*.mcap' --init logs/train/autoencoder.safetensors --mode regress --prior blend --steps 800 -o logs/train/regress-blend.safetensors --force
	$(BIN)/det train --logs 'logs/train/*.mcap' --init logs/train/regress-blend.safetensors --keep-denoiser --mode regress --prior gp --steps 2000 -o logs/train/regress-gp.safetensors --force
	$(BIN)/det train --logs 'logs/train/*.mcap' --init logs/train/regress-gp.safetensors --keep-denoiser --mode regress --steps 0 --decoder-steps 4151 -o dettools/models/sim-regress.safetensors --force
	$(BIN)/det train --logs 'logs/train/*.mcap' --mode csdi --steps 2000 -o dettools/models/sim-csdi.safetensors --force
	$(BIN)/det train-policy --timesteps 400000 --envs 2 -o dettools/models/sim-policy.safetensors --force
	$(BIN)/det train-policy --timesteps 200000 --envs 2 --in-hand -o dettools/models/sim-policy-in-hand.safetensors --force
	# the bands' reference calibration, last: it self-validates every shipped repair model
	$(BIN)/det calibrate --sim 12 --seconds 8 --seed 35000 --jobs 2 -o dettools/models/sim-calibration.json --force

clean:
	rm -rf $(VENV) tests/ts/node_modules
