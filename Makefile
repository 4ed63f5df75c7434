# Two commands on a fresh machine: `make demo` and `make test`.
PY := .venv/bin/python
export MALLOC_MMAP_THRESHOLD_ := 4294967296
export MALLOC_TRIM_THRESHOLD_ := 68719476736

.PHONY: setup demo test bench clean

.venv/.installed: pyproject.toml scripts/setup.sh
	bash scripts/setup.sh

setup: .venv/.installed

demo: setup
	$(PY) -m imavatar demo $(DEMO_ARGS)

# pytest exits 5 when it collects no test: that fails the target, as it should
test: setup
	$(PY) -m pytest $(PYTEST_ARGS)

bench: setup
	$(PY) benchmarks/bench_tracer.py

clean:
	rm -rf .venv build *.egg-info
