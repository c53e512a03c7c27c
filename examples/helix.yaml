# The paper's helical flight: a circle while climbing, with a heavier height weight
# and a Guaranteed-QoS CPU so the control loop is not throttled.
apiVersion: edgempc.io/v1alpha1
kind: MpcController
metadata:
  name: hummingbird-helix
  annotations:
    edgempc.io/trajectory: helix
spec:
  uav:
    name: hummingbird
    rosNamespace: /hummingbird
  mpc:
    horizon: 100
    rateHz: 100
    weights:
      state: [4, 4, 60, 4, 4, 6, 5, 5]
      input: [3, 7, 7]
      inputRate: [3, 7, 7]
  rosMaster:
    port: 11313
  controller:
    metricsPort: 9102
    resources:
      requests: {cpu: "1", memory: 128Mi}
      limits: {cpu: "1", memory: 128Mi}
  rollout:
    autoRollback: true
    analysis: 30s
    revisionHistoryLimit: 5
