# Every target installs into .venv on first use, and again when pyproject.toml changes.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
JOBS   ?= 2
SUBMISSIONS ?= submissions

.PHONY: course site test lab release grade bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e .
	touch $@

course: $(STAMP)
	$(BIN)/dpg-course course --out build/course

# the website again from the notebooks `make course` executed (nothing is re-run)
site: $(STAMP)
	$(BIN)/dpg-course site --out build/course

# JOBS masters run side by side, so each trains its runs one after another (DPGCORE_WORKERS=1): no more
# trainers than cores, and the same numbers (dpgcore/settings.py)
test: $(STAMP)
	DPGCORE_WORKERS=$${DPGCORE_WORKERS:-1} $(BIN)/python -m pytest -n $(JOBS) --nbmake --nbmake-timeout=300 --durations=30 -rfE tests course/masters

# As root (containers, cloud notebooks) JupyterLab refuses to start without --allow-root.
lab: $(STAMP)
	$(BIN)/jupyter lab notebooks $$([ "$$(id -u)" = 0 ] && echo --allow-root)

release: $(STAMP)
	$(BIN)/dpg-course release

grade: $(STAMP)
	$(BIN)/dpg-course grade $(SUBMISSIONS) --jobs $(JOBS)

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_theory.py
	$(BIN)/python benchmarks/bench.py
	$(BIN)/python benchmarks/bench_d4pg.py
	$(BIN)/python benchmarks/bench_pixels.py

clean:
	rm -rf build
