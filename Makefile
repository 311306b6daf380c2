# ovaug: own-voice data augmentation for hearables.
#   make install                  virtualenv in .venv with the package and test tools
#   make models [CONFIG=...]      toy corpus (default) -> downsample -> align -> estimate -> models/*.h5
#   make test                     the test suite (with the doctests of augment/)
#   make lint                     ruff (pyproject.toml [tool.ruff.lint])
#   make docs                     the documentation site (docs/ -> site/, MkDocs, strict)
# Overrides: TALKERS=N UTTERANCES=M (recording-effort subsets), WORKERS=N, SEED=N.

PY      ?= python3
VENV    ?= .venv
BIN     := $(VENV)/bin
OVAUG   := $(BIN)/ovaug
CONFIG  ?= pipelines/toy.toml
OPTS    := --config $(CONFIG) $(if $(WORKERS),--workers $(WORKERS)) $(if $(SEED),--seed $(SEED))
EFFORT  := $(if $(TALKERS),--talkers $(TALKERS)) $(if $(UTTERANCES),--utterances $(UTTERANCES))

.PHONY: docs all install toy models shards shards-real evaluate evaluate-taps sweep bench test lint clean
.PHONY: install-train train compare compare-shards compare-seen compare-extra golden golden-variants

all: models

$(BIN)/activate:
	$(PY) -m venv $(VENV)

install: $(BIN)/activate
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]' -c constraints.txt

$(OVAUG):
	$(MAKE) install

toy: $(OVAUG)
	$(OVAUG) toy --out data/toy

models: $(OVAUG)
	$(OVAUG) models build $(OPTS) $(EFFORT)

# the suite in parallel processes (pytest-xdist), one test file per process at a time so each
# file's fixtures are built once; TEST_WORKERS=0 runs it in this process alone
TEST_WORKERS ?= auto
test: $(OVAUG)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --maxprocesses 4 --dist loadfile

# ruff with the small rule set of pyproject.toml ([tool.ruff.lint]); run by .ci/run before the tests
lint: $(OVAUG)
	$(BIN)/ruff check augment tests ovaug_train bench

# The documentation site: docs/*.md and the API reference from the docstrings, into site/ (any
# warning fails); installs the docs extra (mkdocs, mkdocstrings) once
docs: $(OVAUG)
	$(BIN)/python -c "import mkdocs, mkdocstrings" 2>/dev/null || $(BIN)/pip install -q -e '.[docs]' -c constraints.txt
	$(BIN)/python -m mkdocs build --strict

clean:
	rm -rf work models shards data/toy

# make shards TECHNIQUE=random_phoneme | recorded | ... ; make shards SET=test
TECHNIQUE ?=
SET       ?= train
shards: $(OVAUG)
	$(OVAUG) shards build $(OPTS) $(EFFORT) $(if $(TECHNIQUE),--technique $(TECHNIQUE)) --set $(SET)

# Fidelity of the simulation on the toy corpus and on the real TAPS pairs in ../shared/data
# Rows without a bracket: least squares with the configuration's [simulate] settings (the table's
# note says which); [X]: estimator X; [X+coherence]: with the coherence-matched model.
# The *-paper runs: the paper's whole chain (pipelines/paper.toml's [simulate] and [estimate] keys,
# augment.constants.PAPER_CHAIN: least squares, no high band, no coherence-matched part, the
# resampler before issue #8, random_phoneme over all labels), in their own work folders.
EVAL_ESTIMATORS ?= guarded,guarded+coherence,least-squares+coherence,power-matched
PAPER_SETS := --set simulate.high_band=false --set simulate.resampler=scipy-default --set simulate.random_labels=all \
              --set simulate.coherence_matched=false --set estimate.estimator=least-squares
evaluate: $(OVAUG)
	$(OVAUG) evaluate $(OPTS) --split talker --estimators $(EVAL_ESTIMATORS)
	$(OVAUG) evaluate $(OPTS) --split utterance --estimators $(EVAL_ESTIMATORS)
	$(OVAUG) evaluate --config pipelines/paper.toml --split talker

evaluate-taps: $(OVAUG)
	$(OVAUG) manifest paired ../shared/data/paired_body/taps work/taps/recordings.jsonl --taps --language ko
	$(OVAUG) evaluate --config pipelines/taps.toml --split talker --estimators $(EVAL_ESTIMATORS)
	$(OVAUG) evaluate --config pipelines/taps.toml --split talker $(PAPER_SETS) \
	  --set pipeline.work_dir=work/taps-paper --set estimate.output=models/taps-paper.h5

# Recording-effort sweep (paper Sec. V-B): one model file per number of talkers / utterances
SWEEP_CONFIG     ?= pipelines/effort_sweep.toml
SWEEP_TALKERS    ?= 1 2 3
SWEEP_UTTERANCES ?= 1 3 6 12
sweep: $(OVAUG)
	for t in $(SWEEP_TALKERS); do $(OVAUG) models build --config $(SWEEP_CONFIG) --talkers $$t || exit 1; done
	for u in $(SWEEP_UTTERANCES); do $(OVAUG) models build --config $(SWEEP_CONFIG) --utterances $$u || exit 1; done

# Real speech, noise and HRIRs from ../shared/data with the toy corpus's models
# The FLEURS sample is a flat folder without talker ids (../shared/data/README.md), so each
# file counts as its own talker (--talker-per-file); see manifests/README.md.
shards-real: $(OVAUG)
	$(OVAUG) manifest speech ../shared/data/speech_de/fleurs work/real/fleurs.jsonl --talker-per-file
	$(OVAUG) shards build --config pipelines/shared_real.toml $(if $(TECHNIQUE),--technique $(TECHNIQUE))

# Speed and memory benchmarks (not part of the tests): bench/README.md
bench: $(OVAUG)
	$(BIN)/python bench/bench.py --out bench/results.json
	$(BIN)/python bench/memory_flat.py --out bench/memory.json
	$(BIN)/python bench/long_inputs.py --out bench/long_inputs.json
	$(BIN)/python bench/online_throughput.py --out bench/online.json

# Reference trainer (ovaug_train/, docs/training.md). install-train adds the
# 'train' extra (torch, pesq, pystoi, tqdm); torch itself only if it is missing (TORCH= picks the
# requirement, e.g. TORCH=torch==2.13.0, or a CPU build with PIP_INDEX_URL).
TORCH  ?= torch
install-train: $(OVAUG)
	$(BIN)/python -c "import torch" 2>/dev/null || $(BIN)/pip install -q '$(TORCH)'
	$(BIN)/python -c "import torch, pesq, pystoi, tqdm, matplotlib, ovaug_train" 2>/dev/null && test -x $(BIN)/ovaug-train \
	  || $(BIN)/pip install -q -e '.[train]'

# make train TECHNIQUE=random_phoneme [PRESET=small|paper] [SHARDS=shards/toy/<technique>] [RUN=...]
PRESET ?= small
SHARDS ?= shards/toy/$(TECHNIQUE)
RUN    ?= runs/toy/$(TECHNIQUE)-$(PRESET)
train: install-train
	$(BIN)/ovaug-train train $(SHARDS) --out $(RUN) --preset $(PRESET) $(if $(SEED),--seed $(SEED))

# The paper's downstream comparison (issue 19, docs/training.md "The downstream comparison"): the comparison
# world (augment/recipes/compare_world.py) -> per replicate R the shards of every technique with
# pipeline seed R (other crops, noise, SNRs, directions, talkers a) and the positive control's
# (pipelines/compare_oracle.toml) -> the test set once (held-out noise COMPARE_TEST_NOISE) ->
# models of COMPARE_PRESET per condition and replicate (trainer seed R), bootstrap intervals, one table.
# The paper's own data (docs/training.md): make compare COMPARE_CONFIG=pipelines/hearpiece_compare.toml
#   COMPARE_WORLD= COMPARE_ORACLE= COMPARE_TEST_NOISE=/data/dns5/noise_test COMPARE_PRESET=paper
#   COMPARE_MASK_BOUND=1 COMPARE_LOSS=time_freq_l1 COMPARE_INPUT_NORM=per_mic COMPARE_INEAR_EQ=0 COMPARE_EPOCHS=100 COMPARE_FT_STEPS=0 REPLICATES="0 1 2" COMPARE_JOBS=4 COMPARE_OPTS="--device cuda"
#   COMPARE_CONDITIONS="recorded si_ind si_avg sd_ind sd_avg random_phoneme lowpass sd_ind_otf sd_ind_ft"
COMPARE_CONFIG     ?= pipelines/compare.toml
COMPARE_ORACLE     ?= pipelines/compare_oracle.toml
COMPARE_WORLD      ?= data/compare_world
# the measured run (docs/training.md): 3 recorded train talkers, 6 x 3 test utterances, 16 + 3 corpus talkers (every voice variant)
COMPARE_WORLD_OPTS ?= --train-talkers 3 --test-talkers 6 --test-per-talker 3 --corpus-talkers 16 --corpus-val-talkers 3
COMPARE_TEST_NOISE ?= $(COMPARE_WORLD)/noise/test
COMPARE_SHARDS     ?= shards/compare
COMPARE_OUT        ?= runs/compare
# issue 19 (docs/training.md "The downstream comparison"): `medium` (40,004 parameters; `small`, 13,444, is
# paired -0.03 PESQ below it, "Six test talkers") with masks bounded at +-4
# (--mask-bound; the paper's tanh bound 1 cannot equalize the in-ear signal, bench/compare_floor_losses.py),
# the paper's schedule under a 12-epoch cap, 2 replicates, the conditions the main contrasts need
# (what fits 90 min on the 2 shared cores, docs/training.md; the floors noisy outer and in-ear
# passthrough come free; the lowpass floor and the others: COMPARE_CONDITIONS="recorded si_ind
# si_avg sd_ind sd_avg random_phoneme lowpass oracle sd_ind_otf sd_ind_ft" COMPARE_FT_STEPS=30)
COMPARE_PRESET     ?= medium
COMPARE_MASK_BOUND ?= 4
COMPARE_EPOCHS     ?= 12
COMPARE_FT_STEPS   ?= 0
COMPARE_CONDITIONS ?= recorded si_ind sd_ind random_phoneme oracle
REPLICATES         ?= 0 1
COMPARE_JOBS       ?= 2
# the training loss (ovaug-train --loss): compressed_complex_mse (Braun & Tashev; issue 19: on the same
# shards it lifts every corpus-set model and the positive control over recorded-only, docs/training.md
# "Two other losses"); the paper's: COMPARE_LOSS=time_freq_l1; also mr_stft_mag_l1
COMPARE_LOSS       ?= compressed_complex_mse
# the network's input and in-ear path (issue 19, docs/training.md "Input normalization and an in-ear
# equalizer"): both mics by the noisy outer std (joint) and a learned in-ear equalizer (1); with them
# the positive control beats in-ear passthrough on 18 held-out talkers. The paper's network:
# COMPARE_INPUT_NORM=per_mic COMPARE_INEAR_EQ=0
COMPARE_INPUT_NORM ?= joint
COMPARE_INEAR_EQ   ?= 1
COMPARE_OPTS       ?=
COMPARE_TECHNIQUES := recorded speech_independent_individual speech_independent_averaged \
                      speech_dependent_individual speech_dependent_averaged random_phoneme lowpass
compare-shards: $(OVAUG)
	$(if $(COMPARE_WORLD),$(BIN)/python -m augment.recipes.compare_world --out $(COMPARE_WORLD) $(COMPARE_WORLD_OPTS))
	for r in $(REPLICATES); do \
	  for t in $(COMPARE_TECHNIQUES); do \
	    $(OVAUG) shards build --config $(COMPARE_CONFIG) --technique $$t --seed $$r --out-dir $(COMPARE_SHARDS)/r$$r || exit 1; done; \
	  $(if $(COMPARE_ORACLE),$(OVAUG) shards build --config $(COMPARE_ORACLE) --technique recorded --seed $$r --out-dir $(COMPARE_SHARDS)/r$$r/oracle || exit 1;) \
	done
	$(OVAUG) shards build --config $(COMPARE_CONFIG) --set test --set corpus.noise=$(COMPARE_TEST_NOISE) --out-dir $(COMPARE_SHARDS)

compare: install-train compare-shards
	$(BIN)/ovaug-train compare --config $(COMPARE_CONFIG) --shards $(COMPARE_SHARDS) --out $(COMPARE_OUT) \
	  --preset $(COMPARE_PRESET) --mask-bound $(COMPARE_MASK_BOUND) --epochs $(COMPARE_EPOCHS) --ft-steps $(COMPARE_FT_STEPS) --loss $(COMPARE_LOSS) \
	  --input-norm $(COMPARE_INPUT_NORM) $(if $(filter 1,$(COMPARE_INEAR_EQ)),--inear-eq) --replicates $(REPLICATES) --conditions $(COMPARE_CONDITIONS) --jobs $(COMPARE_JOBS) $(COMPARE_OPTS)

# Issue 19's diagnosis: make compare's models scored on the test talkers' utterances through the
# recorded train talkers' channels (the world's test_seen.jsonl; the same noise and SNRs as the test
# set): runs/compare_seen/compare.md beside runs/compare/compare.md (per test talker included)
compare-seen: $(OVAUG)
	$(OVAUG) shards build --config $(COMPARE_CONFIG) --set test --set corpus.noise=$(COMPARE_TEST_NOISE) \
	  --set corpus.recordings=$(COMPARE_WORLD)/test_seen.jsonl --set pipeline.name=compare_seen --out-dir shards/compare_seen
	$(BIN)/python bench/compare_other_test_set.py $(COMPARE_OUT) shards/compare_seen/test runs/compare_seen --jobs $(COMPARE_JOBS)

# More held-out test talkers for the same models (issue 19): COMPARE_EXTRA_TALKERS new talkers x 3
# utterances beside the world (its training data untouched), scored like compare-seen
COMPARE_EXTRA_TALKERS ?= 12
compare-extra: $(OVAUG)
	$(BIN)/python bench/compare_extra_test_talkers.py $(COMPARE_WORLD) --talkers $(COMPARE_EXTRA_TALKERS) --per-talker 3
	$(OVAUG) shards build --config $(COMPARE_CONFIG) --set test --set corpus.noise=$(COMPARE_TEST_NOISE) \
	  --set corpus.recordings=$(COMPARE_WORLD)/test_extra.jsonl --set pipeline.name=compare_extra --out-dir shards/compare_extra
	$(BIN)/python bench/compare_other_test_set.py $(COMPARE_OUT) shards/compare_extra/test runs/compare_extra --jobs $(COMPARE_JOBS)

# The golden shards (tests/golden_shards.py): rewrite the recorded md5s and value fingerprints
# after an intended DSP change (and say so in the commit message)
golden: $(OVAUG)
	$(BIN)/python tests/golden_shards.py --write

# The same build under other BLAS kernels and numpy SIMD paths: bytes identical? values in contract?
golden-variants: $(OVAUG)
	$(BIN)/python tests/golden_shards.py --variants
