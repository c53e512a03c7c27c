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
    # Requests equal to limits: the Guaranteed QoS class. Half a core is several times what
    # the loop uses (about 7% of one) and leaves room for a control plane that runs as pods
    # on a 2-core node (kind's asks for 850m) beside the other examples.
    resources:
      requests: {cpu: 500m, memory: 128Mi}
      limits: {cpu: 500m, memory: 128Mi}
  rollout:
    autoRollback: true
    analysis: 30s
    revisionHistoryLimit: 5
