# Two commands do all the set-up on a fresh machine: `make test` and `make reports`.
# Both build .venv when it is missing or when requirements.lock / pyproject.toml changed.
PY      := .venv/bin/python
STAMP   := .venv/.installed
CORES   ?= 2
PROFILE ?= tiny

.PHONY: test reports foundation venv clean-results

venv: $(STAMP)

$(STAMP): requirements.lock pyproject.toml
	test -x $(PY) || python3 -m venv .venv
	$(PY) -m pip install --quiet --upgrade pip
	# torch first, by its exact version: pip takes the CPU wheel on this disk (never torchvision).
	$(PY) -m pip install --quiet --no-compile torch==2.13.0
	$(PY) -m pip install --quiet --no-compile -r requirements.lock
	$(PY) -m pip install --quiet --no-deps -e .
	# Byte-compiled once, on both cores (pip compiles file by file): where PYTHONDONTWRITEBYTECODE
	# is set, as here, no process writes .pyc files, and without these every process would compile
	# every module it imports again (the suite took 18.5 min, not 9). Left out: torch's one file
	# of Python 3.12 syntax, which pip's compile skips too.
	$(PY) -m compileall -q -j 0 -x 'py312_intrinsics\.py$$' .venv/lib
	touch $(STAMP)

test: $(STAMP)
	.venv/bin/ruff check src tests benchmarks
	$(PY) -m compileall -q src  # the package's own modules, which the suite's processes import again and again
	$(PY) -m pytest

reports: $(STAMP)
	.venv/bin/snakemake --cores $(CORES) --config profile=$(PROFILE) -- reports/all

# Rebuild the profile's foundation from scratch (tokenizer, towers, language models, Step I models,
# data checks) and ship it into foundation/$(PROFILE)/ with its manifest (commit the folder), timed:
# snakemake --forceall --config profile=$(PROFILE) shipped_foundation=false -- foundation/$(PROFILE)/manifest.json,
# its output in benchmarks/results/foundation_$(PROFILE).log, its record foundation_$(PROFILE).json.
foundation: $(STAMP)
	$(PY) benchmarks/dag_bench.py --foundation --profile $(PROFILE) --cores $(CORES)

clean-results:
	rm -rf results/$(PROFILE) reports/$(PROFILE)
