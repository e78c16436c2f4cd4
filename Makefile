# Loom: `make demo` sets up and runs the door demo; `make test` sets up and runs every test.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
TOOLS := $(CURDIR)/.tools/bin
BUF_VERSION := v1.75.0
GRPCURL_VERSION := v1.9.3
HEALTH_PROBE_VERSION := v0.4.63
# The Helm chart's tools (make helm-tools): helm as its release is built (its version, and the Kubernetes it
# assumes by default: that of its client-go), kubeconform, and Kubernetes' JSON schemas from kubernetes-validate.
HELM_VERSION := v3.22.2
HELM_KUBE_MINOR := 37
KUBECONFORM_VERSION := v0.8.0
HELM_LDFLAGS := -X helm.sh/helm/v3/internal/version.version=$(HELM_VERSION) \
  $(foreach p,pkg/lint/rules pkg/chartutil,-X helm.sh/helm/v3/$(p).k8sVersionMajor=1 -X helm.sh/helm/v3/$(p).k8sVersionMinor=$(HELM_KUBE_MINOR))
PODMAN_COMPOSE_VERSION := 1.6.0
NODE_HOST := tests/integration/hosts/node
WEB := services/web
export PATH := $(CURDIR)/$(BIN):$(TOOLS):$(PATH)

.PHONY: setup proto philote-proto interop-venv tools helm-tools test-helm mbpoll netns-tools node-hosts fmu-tools \
  gltf-validator web-assets chromium lint contract-release test test-unit \
  test-integration test-deploy deploy-tools demo bench dist clean

setup: $(VENV)/.installed proto philote-proto web-assets

$(VENV)/.installed: requirements.lock pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -r requirements.lock
	$(BIN)/python scripts/gen_proto.py
	@# the distribution was called `loom` before 0.2.0 (now loom-mdo): a venv of then has it beside the new one
	@if $(BIN)/python -m pip show --quiet loom >/dev/null 2>&1; then $(BIN)/python -m pip uninstall --quiet -y loom; fi
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	touch $@

# The Python code of the contract is generated from proto/ by every build, never edited.
proto: $(VENV)/.installed
	$(BIN)/python scripts/gen_proto.py

# Philote's contract (adapters/philote/, docs/interop.md): Python code generated for Loom's grpcio and protobuf
# from the serialized descriptors in philote-mdo's sdist, downloaded once (pinned by hash) into .tools/philote/.
PHILOTE_VERSION := 0.8.0
PHILOTE_SHA256 := 20eedd71c068852a83e426a568591f8c666655173c1fa0325ccc03d2cfaf682d
PHILOTE_SDIST := .tools/philote/philote_mdo-$(PHILOTE_VERSION).tar.gz
philote-proto: adapters/philote/disciplines_pb2_grpc.py
adapters/philote/disciplines_pb2_grpc.py: $(PHILOTE_SDIST) scripts/gen_proto.py $(VENV)/.installed
	$(BIN)/python scripts/gen_proto.py --philote $(PHILOTE_SDIST)
$(PHILOTE_SDIST):
	mkdir -p .tools/philote
	echo "philote-mdo==$(PHILOTE_VERSION) --hash=sha256:$(PHILOTE_SHA256)" > .tools/philote/sdist.txt
	$(BIN)/python -m pip download --quiet --disable-pip-version-check --no-deps --no-binary :all: --require-hashes \
	  -r .tools/philote/sdist.txt -d .tools/philote

# The interop tests' own venv (tests/interop/): OpenMDAO and philote-mdo, exactly as tests/interop/requirements.txt
# pins them, apart from Loom's (philote-mdo pins grpcio and protobuf below Loom's), so the two meet only on the wire.
INTEROP_VENV := .venv-interop
interop-venv: $(INTEROP_VENV)/.installed
$(INTEROP_VENV)/.installed: tests/interop/requirements.txt
	$(PYTHON) -m venv $(INTEROP_VENV)
	$(INTEROP_VENV)/bin/python -m pip install --quiet --disable-pip-version-check --no-deps -r tests/interop/requirements.txt
	touch $@

# buf lints the contract; grpcurl, grpc-health-probe and mbpoll are the stock tools the tests use;
# ip, ss (iproute2) and nft (nftables) make the network namespaces of tests/integration/test_network.py.
tools: $(TOOLS)/buf $(TOOLS)/grpcurl $(TOOLS)/grpc-health-probe mbpoll netns-tools
mbpoll:
	@command -v mbpoll >/dev/null || { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mbpoll; } \
	  || echo "make: could not install mbpoll (needs root and Debian's packages); its Modbus test will be skipped"
netns-tools:
	@{ command -v ip && command -v ss && command -v nft; } >/dev/null || { apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq iproute2 nftables; } \
	  || echo "make: could not install iproute2 and nftables (needs root and Debian's packages); the namespace tests will be skipped"
# The compilers with which the FMU tests build their FMI 3.0 FMU from C sources (fmpy.build runs CMake, from PyPI,
# whose default project languages are C and C++).
fmu-tools:
	@{ command -v cc && command -v c++; } >/dev/null || { apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq gcc g++ libc6-dev; } \
	  || echo "make: could not install gcc (needs root and Debian's packages); the FMI 3.0 FMU tests will be skipped"
$(TOOLS)/buf:
	GOBIN=$(TOOLS) GOFLAGS=-mod=mod go install github.com/bufbuild/buf/cmd/buf@$(BUF_VERSION)
$(TOOLS)/grpcurl:
	GOBIN=$(TOOLS) GOFLAGS=-mod=mod go install github.com/fullstorydev/grpcurl/cmd/grpcurl@$(GRPCURL_VERSION)
$(TOOLS)/grpc-health-probe:
	GOBIN=$(TOOLS) GOFLAGS=-mod=mod go install github.com/grpc-ecosystem/grpc-health-probe@$(HEALTH_PROBE_VERSION)

# The Helm chart (deploy/helm/loom): helm and kubeconform at pinned versions, and kubernetes-validate (whose
# schemas kubeconform reads, offline) with the exact pins of deploy/helm/requirements.txt, in .venv.
helm-tools: setup $(TOOLS)/helm $(TOOLS)/kubeconform $(VENV)/.helm-tools
$(TOOLS)/helm:
	GOBIN=$(TOOLS) GOFLAGS=-mod=mod go install -ldflags '$(HELM_LDFLAGS)' helm.sh/helm/v3/cmd/helm@$(HELM_VERSION)
$(TOOLS)/kubeconform:
	GOBIN=$(TOOLS) GOFLAGS=-mod=mod go install github.com/yannh/kubeconform/cmd/kubeconform@$(KUBECONFORM_VERSION)
$(VENV)/.helm-tools: deploy/helm/requirements.txt $(VENV)/.installed
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -r deploy/helm/requirements.txt -c requirements.lock
	touch $@

# helm lint, helm template | kubeconform -strict, and the rendered objects checked against the project files.
test-helm: helm-tools
	$(BIN)/python -m pytest -q tests/deploy/test_helm.py

# The Node.js model host of the integration tests: its packages, exactly as package-lock.json pins them.
node-hosts: $(NODE_HOST)/node_modules/.package-lock.json
$(NODE_HOST)/node_modules/.package-lock.json: $(NODE_HOST)/package-lock.json
	@if command -v npm >/dev/null; then cd $(NODE_HOST) && npm ci --ignore-scripts --no-audit --no-fund; \
	  else echo "make: npm is not installed, so the Node.js model host has no packages (its tests need them)"; fi

# The Khronos glTF validator (npm gltf-validator) and three.js's GLTFLoader (npm three), which the tests run on
# every GLB Loom writes, and <model-viewer> (npm @google/model-viewer, for tests/integration/test_model_viewer.py),
# as tools/gltf-validator/package-lock.json pins them.
GLTF_VALIDATOR := tools/gltf-validator
gltf-validator: $(GLTF_VALIDATOR)/node_modules/.package-lock.json
$(GLTF_VALIDATOR)/node_modules/.package-lock.json: $(GLTF_VALIDATOR)/package-lock.json
	@if command -v npm >/dev/null; then cd $(GLTF_VALIDATOR) && npm ci --ignore-scripts --no-audit --no-fund; \
	  else echo "make: npm is not installed, so the glTF validator is missing (the GLB tests need it)"; fi

# three.js for `loom web` (services/web/package.json, exactly as its package-lock.json pins it), served by Loom itself.
web-assets: $(WEB)/node_modules/.package-lock.json
$(WEB)/node_modules/.package-lock.json: $(WEB)/package-lock.json
	@if command -v npm >/dev/null; then cd $(WEB) && npm ci --ignore-scripts --no-audit --no-fund; \
	  else echo "make: npm is not installed, so \`loom web\` has no three.js (its pages and tests need it)"; fi

# Debian's Chromium for the browser tests (tests/integration/test_web_e2e.py drive it with Playwright; never
# `playwright install`, which downloads a browser build of its own).
chromium:
	@command -v chromium >/dev/null || { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; } \
	  || echo "make: could not install chromium (needs root and Debian's packages); the browser tests will be skipped"

# google/rpc/*.proto for buf, from the pinned googleapis-common-protos (its Python code is what runs).
GOOGLE_RPC := $(CURDIR)/.tools/proto/google/rpc
$(GOOGLE_RPC)/status.proto: $(VENV)/.installed
	mkdir -p $(GOOGLE_RPC)
	cp $$($(BIN)/python -c 'import google.rpc.status_pb2 as s, pathlib; print(pathlib.Path(s.__file__).parent)')/{status,code,error_details}.proto $(GOOGLE_RPC)/

# The released contract: buf breaking compares proto/ with it, so an accidental break fails `make lint`
# and a deliberate one is a visible edit of proto/released.json (`make contract-release`).
RELEASED := proto/released.json

lint: setup tools $(GOOGLE_RPC)/status.proto
	$(TOOLS)/buf lint
	$(TOOLS)/buf format --diff --exit-code
	$(TOOLS)/buf build --exclude-source-info -o $(CURDIR)/.tools/contract.json
	$(TOOLS)/buf breaking $(CURDIR)/.tools/contract.json --against $(RELEASED) --exclude-imports
	$(BIN)/ruff check .
	$(BIN)/lint-imports

contract-release: tools $(GOOGLE_RPC)/status.proto
	$(TOOLS)/buf build --exclude-source-info -o $(RELEASED)

# The test files run on every core (pytest-xdist), each file's tests together in one worker: the integration tests
# wait mostly on processes they start, so two workers on two cores halve the wall time.
test: setup lint node-hosts fmu-tools interop-venv gltf-validator chromium
	$(BIN)/python -m pytest --numprocesses auto --dist loadfile

test-unit: setup gltf-validator
	$(BIN)/python -m pytest tests/unit

test-integration: setup tools node-hosts fmu-tools interop-venv gltf-validator chromium
	$(BIN)/python -m pytest tests/integration

# The containers of deploy/: podman, runc and mmdebstrap from Debian's packages (as root), podman-compose from PyPI
# into .venv; then the image is built here (deploy/build-image.sh: a local Debian base and a wheelhouse, both
# kept in .tools/deploy/) and tests/deploy/ runs the door project as a compose stack against it.
deploy-tools:
	@{ command -v podman && command -v runc && command -v mmdebstrap; } >/dev/null || { apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq podman runc mmdebstrap; }
	@$(BIN)/python -m pip show podman-compose 2>/dev/null | grep -qx 'Version: $(PODMAN_COMPOSE_VERSION)' || \
	  $(BIN)/python -m pip install --quiet --disable-pip-version-check podman-compose==$(PODMAN_COMPOSE_VERSION)

test-deploy: setup deploy-tools helm-tools $(TOOLS)/grpc-health-probe
	image=$$(deploy/build-image.sh) && LOOM_TEST_DEPLOY=1 LOOM_IMAGE=$$image $(BIN)/python -m pytest tests/deploy

demo: setup chromium
	$(BIN)/python scripts/demo.py

bench: setup
	$(BIN)/python benchmarks/run_all.py

# The sdist and, built from it, the wheel (the build generates the contract's code from proto/): into out/dist/.
dist: setup
	rm -rf out/dist
	$(BIN)/python -m build --outdir out/dist .

clean:
	-$(BIN)/loom down
	rm -rf $(VENV) $(INTEROP_VENV) .tools .loom out loom/v1 loom/evolution $(NODE_HOST)/node_modules adapters/philote/*_pb2*.py \
	  $(GLTF_VALIDATOR)/node_modules $(WEB)/node_modules
