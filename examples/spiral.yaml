# The paper's spiral flight: a widening circle at constant height.
apiVersion: edgempc.io/v1alpha1
kind: MpcController
metadata:
  name: hummingbird-spiral
  annotations:
    edgempc.io/trajectory: spiral
spec:
  uav:
    name: hummingbird
    rosNamespace: /hummingbird
  mpc:
    horizon: 100
    rateHz: 100
    solver:
      kind: riccati
      tolerance: 1.0e-5
      maxIterations: 30
      timeBudget: 8ms
  rosMaster:
    port: 11312                 # a second master on the same node needs its own port
  controller:
    metricsPort: 9101
    # A CPU request makes the MPC pod Burstable: see examples/circle.yaml.
    resources:
      requests: {cpu: 100m}
  slo:
    executionP99: 5ms
    window: 10s
    minSamples: 500
