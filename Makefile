# dsmtiles: `make demo` runs the main job on the built-in synthetic scene; `make test` runs all tests.
# Both install what they need first (scripts/setup, idempotent).

CARGO ?= cargo
PROFILE ?= release
BIN := target/$(PROFILE)/dsmtiles
PLUGIN_DIR := target/$(PROFILE)/gdalplugins
GDAL_PLUGIN_INSTALL_DIR ?= $(shell gdal-config --plugindir 2>/dev/null || echo /usr/lib/x86_64-linux-gnu/gdalplugins)

.PHONY: all setup build plugin demo test fmt clippy unit api-conformance bench openapi install-plugin clean

all: build

setup:
	@scripts/setup

build: setup
	$(CARGO) build --profile $(PROFILE) --workspace
	@$(MAKE) --no-print-directory plugin

# GDAL loads plugins named gdal_<DRIVER>.so from GDAL_DRIVER_PATH or its plugin directory.
plugin:
	@mkdir -p $(PLUGIN_DIR)
	@cp target/$(PROFILE)/libdsmtiles_gdal.so $(PLUGIN_DIR)/gdal_DSMTILES.so

install-plugin: build
	install -D -m 0644 $(PLUGIN_DIR)/gdal_DSMTILES.so $(GDAL_PLUGIN_INSTALL_DIR)/gdal_DSMTILES.so

demo: build
	scripts/demo

fmt:
	$(CARGO) fmt --all -- --check

# The second run is the slim GPU build's feature set (engine + tch, no GDAL/PROJ; scripts/gpu-check).
clippy:
	$(CARGO) clippy --profile $(PROFILE) --workspace --all-targets -- -D warnings
	$(CARGO) clippy --profile $(PROFILE) -p dsmtiles-engine --no-default-features --features net --all-targets -- -D warnings

unit:
	$(CARGO) test --profile $(PROFILE) --workspace

# Schemathesis against a running server and the committed OpenAPI document.
api-conformance: build
	DSMTILES_BIN=$(BIN) scripts/schemathesis-check

test: setup fmt clippy build unit api-conformance

bench: build
	$(CARGO) bench --workspace

openapi: build
	$(BIN) openapi -o openapi/openapi.yaml

clean:
	$(CARGO) clean
