# edge-mpc: thin targets over cargo and the scripts.
#   make demo   the main job: a local cluster (unless KUBECONFIG names one), the operator,
#               an MpcController flying the simulated UAV, a flight report
#   make test   every test: lint, unit and ROS interop tests, e2e on a real cluster

CARGO ?= cargo
export EDGE_MPC_CACHE ?= /var/cache/edge-mpc

.PHONY: all build crds lint unit e2e e2e-kind test images cluster-up cluster-down kind-up kind-down bench bench-handover bench-failover scale fuzz flights demo demo-local fmt install

all: build

build:
	$(CARGO) build --workspace --all-targets

# The kubectl plugin: kubectl runs kubectl-mpc from PATH for `kubectl mpc ...`.
PREFIX ?= /usr/local
install:
	$(CARGO) install --locked --path kubectl-mpc --root $(PREFIX)

crds:
	$(CARGO) run -q -p edge-mpc-operator --bin crdgen > crds/mpccontroller.yaml

fmt:
	$(CARGO) fmt --all

lint:
	$(CARGO) fmt --all --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings

# Unit tests, the CRD drift check, and the ROS interop tests against a real rosmaster.
unit:
	$(CARGO) test --workspace --exclude edge-mpc-e2e

# Builds and loads the images: into the local cluster, or the cluster KUBECONFIG names
# (kind: kind load image-archive; microk8s and others: prints the commands to run on the node).
images:
ifeq ($(strip $(KUBECONFIG)),)
	e2e/cluster/cluster.sh up
endif
	scripts/images.sh

# End-to-end tests on a real cluster; one at a time, since the pods share the node's ports.
E2E_ARGS ?=
e2e: images
	$(CARGO) test -p edge-mpc-e2e $(E2E_ARGS) -- --test-threads=1

test: lint unit e2e

cluster-up:
	e2e/cluster/cluster.sh up

cluster-down:
	e2e/cluster/cluster.sh down

# A kind cluster on this machine (podman, a node image built here; e2e/kind/kind.sh).
kind-up:
	e2e/kind/kind.sh up

kind-down:
	e2e/kind/kind.sh down

# Every e2e test on a fresh kind cluster, as a kind user runs them (all of them, even after
# a failure). Fresh, as CI's local cluster is: the security test cannot install the
# admission policy twice on one API server (kubernetes/kubernetes#133827).
e2e-kind:
	e2e/kind/kind.sh down
	e2e/kind/kind.sh up
	KUBECONFIG=$$(e2e/kind/kind.sh kubeconfig) $(MAKE) e2e E2E_ARGS=--no-fail-fast

bench:
	$(CARGO) bench -p edge-mpc --bench solvers

# 20 handovers and 10 rollbacks in one flight on the cluster, every command's arrival
# recorded on the UAV side: the gap, and the time from spec change or breach to handover.
bench-handover: images
	$(CARGO) test -p edge-mpc-e2e --test handover_bench -- --ignored --nocapture --test-threads=1

# Each fault of the commanding controller (kill -9, forced pod delete, SIGSTOP 2 s) 10
# times with a hot standby and 10 times without, in one flight: the longest gap at the UAV.
bench-failover: images
	$(CARGO) test -p edge-mpc-e2e --test failover_bench -- --ignored --nocapture --test-threads=1

# The ROS client's property tests with new random cases each run (make test runs a fixed
# seed): FUZZ_CASES per target, 100000 by default.
FUZZ_CASES ?= 100000
fuzz:
	FUZZ_SEED=random FUZZ_CASES=$(FUZZ_CASES) $(CARGO) test --release -p edge-mpc-ros --test fuzz -- --nocapture

# A fleet on one edge node: K = 1, 10, 20, 40, 60 UAVs (EDGE_MPC_SCALE_KS), each with its
# own MpcController, ROS master and MPC pod, flown together for 30 s (EDGE_MPC_SCALE_SECONDS)
# by one simulator process; per K the UAVs' numbers, CPU and memory per pod, the operator's
# CPU, memory and API requests, the node's load. Table, JSON and scale.png in target/scale
# (EDGE_MPC_SCALE_OUT). Then the operator at rest with EDGE_MPC_SCALE_IDLE (300)
# MpcControllers that cannot fly: its memory, the time until each has a status, its
# requests and reconciles per second.
scale: images
	EDGE_MPC_E2E_RELEASE=1 $(CARGO) test -p edge-mpc-e2e --test scale -- --ignored --nocapture --test-threads=1

# The README's flight table: every trajectory without and with the paper's delays and
# RotorS' noise on the cluster, and the comparisons (about 20 minutes).
flights:
	scripts/flights.sh

demo:
	scripts/demo.sh

# The same flight with rosmaster, the controller and the simulator as plain local processes.
demo-local:
	scripts/demo.sh --local
