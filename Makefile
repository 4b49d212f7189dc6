# mts-eval: every command a user or CI needs, run from the repo root.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
JOBS ?= 2

.PHONY: test lint coverage bench fuzz install demo cameras array-size single-view table2 calibration accuracy table2-authors clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

# The suite on $(JOBS) workers (pytest-xdist), with the library's line coverage (processes
# that parallel runs start are not traced); below COVERAGE_MIN percent it fails.
COVERAGE_MIN ?= 88
test: $(STAMP)
	$(BIN)/python -m pytest -n $(JOBS) --cov=mts_eval --cov-report=term:skip-covered \
		--cov-fail-under=$(COVERAGE_MIN)

# The same, listing the lines no test runs.
coverage: $(STAMP)
	$(BIN)/python -m pytest -n $(JOBS) --cov=mts_eval --cov-report=term-missing:skip-covered

# Every mutant of the fuzz suite (>= 300 recordings) through every command; make test runs
# a seeded subset of them.
fuzz: $(STAMP)
	MTS_FUZZ=full $(BIN)/python -m pytest tests/test_fuzz.py

lint: $(STAMP)
	$(BIN)/ruff check mts_eval tests
	$(BIN)/ruff format --check mts_eval tests
	$(BIN)/mypy mts_eval

bench: $(STAMP)
	$(BIN)/python -m mts_eval.bench --out reports/bench.json

# A small simulated dataset (both methods, eight occlusion angles), replayed and reported.
datasets/demo/manifest.toml: | $(STAMP)
	$(BIN)/mts-eval simulate datasets/demo --grid real --trials 8 --jobs $(JOBS) --seed 1

demo: datasets/demo/manifest.toml
	$(BIN)/mts-eval report datasets/demo --by theta --segmenter ground-truth --rerun \
		--out reports/demo --force
	@echo
	@echo "reports/demo/table.html   the table and plots (open in a browser)"
	@echo "reports/demo/rrd/*.rrd    one Rerun recording per trial: .venv/bin/rerun reports/demo/rrd/t0000-3dmts.rrd"
	@echo "datasets/demo/recordings  the simulated ROS 1 bags (harvey-2019 layout)"

# The paper's simulation experiment (Table I grid, 400 scenes x both methods) -> Table II.
datasets/table2/manifest.toml: | $(STAMP)
	$(BIN)/mts-eval simulate datasets/table2 --grid table2 --jobs $(JOBS) --seed 0

table2: datasets/table2/manifest.toml
	$(BIN)/mts-eval replay datasets/table2 --segmenter logged --jobs $(JOBS) \
		--out reports/table2/replay --force
	for by in theta w r sigma; do \
		$(BIN)/mts-eval report reports/table2/replay --by $$by --max-trial-plots 0 \
			--out reports/table2/$$by --force || exit 1; done

# The authors' own Table II run (authors-vrep grid: 540 scenes x both methods, their loop).
datasets/table2-authors/manifest.toml: | $(STAMP)
	$(BIN)/mts-eval simulate datasets/table2-authors --grid authors-vrep --jobs $(JOBS) --seed 0

table2-authors: datasets/table2-authors/manifest.toml
	$(BIN)/mts-eval replay datasets/table2-authors --segmenter logged --jobs $(JOBS) \
		--out reports/table2-authors/replay --force
	for by in theta w r sigma; do \
		$(BIN)/mts-eval report reports/table2-authors/replay --by $$by --max-trial-plots 0 \
			--out reports/table2-authors/$$by --force || exit 1; done

# Which modelling choice explains the gap to the paper's Table II (authors-vrep grid,
# 25 scenes x 2 sigma x 2 methods per option; about 25 min on 2 cores).
calibration: $(STAMP)
	$(BIN)/mts-eval calibrate reports/calibration --scenes 25 --jobs $(JOBS) --force

# How close the array's gradient comes to the true one: noise-free simulated approaches with
# harvey-2019 and spheres r = 0.06 / 0.12 m, replayed with both gradient forms; the gradient
# error tables are reports/accuracy/<form>-<array>/gradient_error.csv.
datasets/accuracy-harvey/manifest.toml: | $(STAMP)
	$(BIN)/mts-eval simulate datasets/accuracy-harvey --grid real --trials 8 --seed 5 \
		--method 3dmts --jobs $(JOBS)
datasets/accuracy-spheres/manifest.toml: | $(STAMP)
	$(BIN)/mts-eval simulate datasets/accuracy-spheres --grid spheres --seed 5 \
		--method 3dmts --jobs $(JOBS)

accuracy: datasets/accuracy-harvey/manifest.toml datasets/accuracy-spheres/manifest.toml
	for form in paper relative; do for array in harvey spheres; do \
		$(BIN)/mts-eval report datasets/accuracy-$$array --by r --segmenter ground-truth \
			--gradient $$form --max-trial-plots 0 --out reports/accuracy/$$form-$$array \
			--force || exit 1; done; done

clean:
	rm -rf $(VENV) build *.egg-info

# Fewer cameras (#16): the real-rig grid run closed loop with each camera subset (both
# methods, the same 24 scenes), reported by array: dA, paired intervals, and the angle of
# 3DMTS's gradient to the true one (median, p90), as reports/cameras/table.md and a plot.
CAMERA_SUBSETS := all plus corners
datasets/cameras-%/manifest.toml: | $(STAMP)
	$(BIN)/mts-eval simulate datasets/cameras-$* --grid real --trials 24 --seed 0 \
		--geometry harvey-2019:cameras=$* --jobs $(JOBS)

cameras: $(foreach s,$(CAMERA_SUBSETS),datasets/cameras-$(s)/manifest.toml)
	$(BIN)/mts-eval report $(foreach s,$(CAMERA_SUBSETS),datasets/cameras-$(s)) --by array \
		--segmenter logged --max-trial-plots 0 --out reports/cameras --force

# The array's radius (#16): sphere arrays r = 0.01 .. 0.12 m closed loop (84 scenes, both
# methods, sigma 0.001 and 0.01), reported by r: dA with paired intervals and the gradient's
# angle to the true one, as reports/array-size/table.md and summary_by_r.png.
datasets/array-size/manifest.toml: | $(STAMP)
	$(BIN)/mts-eval simulate datasets/array-size --grid array-size --jobs $(JOBS) --seed 0

array-size: datasets/array-size/manifest.toml
	$(BIN)/mts-eval report datasets/array-size --by r --segmenter logged --max-trial-plots 0 \
		--out reports/array-size --force


# A single view against the array (#16): 48 real-rig scenes run by 3DMTS give the training
# examples (export), mask-moments is fitted on them, and 24 new scenes are run closed loop
# by 3DMTS, naive and the single view steered by that model. The report compares dA
# (paired single-view - 3DMTS and - naive) and, on the 3DMTS steps, the estimator's and the
# array's angle to the true gradient: reports/single-view/table.md.
datasets/single-view-train/manifest.toml: | $(STAMP)
	$(BIN)/mts-eval simulate datasets/single-view-train --grid real --trials 48 --seed 10 \
		--method 3dmts --jobs $(JOBS)

datasets/single-view-model.toml: datasets/single-view-train/manifest.toml
	$(BIN)/mts-eval export datasets/single-view-train --segmenter logged \
		--out datasets/single-view-export --force
	$(BIN)/mts-eval estimator fit datasets/single-view-export \
		--out datasets/single-view-model.toml --force

SINGLE_VIEW := mask-moments:model=datasets/single-view-model.toml
datasets/single-view-test/manifest.toml: datasets/single-view-model.toml
	rm -rf datasets/single-view-test
	$(BIN)/mts-eval simulate datasets/single-view-test --grid real --trials 24 --seed 20 \
		--method 3dmts --method naive --method single-view --estimator $(SINGLE_VIEW) \
		--jobs $(JOBS)

single-view: datasets/single-view-test/manifest.toml
	$(BIN)/mts-eval report datasets/single-view-test --by theta --segmenter logged \
		--estimator $(SINGLE_VIEW) --max-trial-plots 0 --out reports/single-view --force
