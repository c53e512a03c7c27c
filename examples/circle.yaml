# The paper's circular flight: the RotorS hummingbird at N = 100, 100 Hz.
# Every field not written here takes its default (kubectl explain mpc.spec).
apiVersion: edgempc.io/v1alpha1
kind: MpcController
metadata:
  name: hummingbird-circle
  annotations:
    edgempc.io/trajectory: circle      # what the demo's reference publisher flies
spec:
  uav:
    name: hummingbird
    rosNamespace: /hummingbird
    massKg: 0.716
  mpc:
    horizon: 100
    rateHz: 100
    weights:
      state: [4, 4, 40, 4, 4, 3, 5, 5]
      input: [3, 7, 7]
      inputRate: [3, 7, 7]
    constraints:
      thrust: {min: 3.0, max: 15.5}
      roll: {max: 0.4}
      pitch: {max: 0.4}
      angleChangePerStep: 0.1
  slo:
    executionP99: 5ms
    uplinkP99: 30ms
    downlinkP99: 30ms
    deadlineMissRatio: 0.01
    window: 10s
  controller:
    # A CPU request makes the MPC pod Burstable. Without one it is BestEffort (cgroup CPU
    # weight 2), and where the control plane runs as pods on the same node (kind, kubeadm)
    # kube-apiserver and etcd (weights 256 and 102) took the CPU from it: the UAV saw
    # 110-180 ms without commands; with 100m, under 50 ms. The loop uses about 7% of a core.
    resources:
      requests: {cpu: 100m}
