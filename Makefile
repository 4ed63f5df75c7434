# `make demo` and `make test` on a fresh machine; `make avatar VIDEO=me.mp4` for your own video.
PY := .venv/bin/python
export MALLOC_MMAP_THRESHOLD_ := 4294967296
export MALLOC_TRIM_THRESHOLD_ := 68719476736

.PHONY: setup demo avatar test bench clean

# the core and the preprocess environment; stops with one line if either fails
.venv/.installed: pyproject.toml scripts/setup.sh scripts/setup_preprocess.sh scripts/debian.sh scripts/setup_three.sh
	bash scripts/setup.sh

# what only the tests need: pytest, Xvfb, Chromium and the npm packages of the browser tests
.venv/.test-installed: .venv/.installed scripts/setup_test.sh scripts/setup_web.sh scripts/setup_three.sh
	bash scripts/setup_test.sh

setup: .venv/.installed

demo: setup
	$(PY) -m imavatar demo $(DEMO_ARGS)

avatar: setup
	@test -n "$(VIDEO)" || { echo "usage: make avatar VIDEO=me.mp4 [AVATAR_ARGS='--minutes 30 --out runs/me']" >&2; exit 2; }
	$(PY) -m imavatar avatar "$(VIDEO)" $(AVATAR_ARGS)

# pytest exits 5 when it collects no test: that fails the target, as it should. One worker per core
# (pytest-xdist; each keeps torch to one thread, tests/conftest.py): 520 s against 870 s in one process on
# two cores. TEST_WORKERS=0 runs them in this process.
TEST_WORKERS ?= auto
test: .venv/.test-installed
	$(PY) -m pytest -n $(TEST_WORKERS) --maxprocesses 4 $(PYTEST_ARGS)

bench: setup
	$(PY) benchmarks/bench_tracer.py

clean:
	rm -rf .venv .venv-preprocess build *.egg-info
