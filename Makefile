# The two commands of the README's quick start. Both set up .venv on first use.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: demo test setup bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip
	$(VENV)/bin/pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

DEMO_CAPTURE := tests/fixtures/vlp16/opendlv_vlp16_sampleshort_strongest.pcap

demo: $(STAMP)
	$(VENV)/bin/hexplore lidar decode $(DEMO_CAPTURE) --out out/demo/points.npz
	$(VENV)/bin/hexplore lidar info $(DEMO_CAPTURE)

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q

clean:
	rm -rf $(VENV) out
