# The API server must refuse this MpcController; each mistake below gets a message
# that says what to fix.
apiVersion: edgempc.io/v1alpha1
kind: MpcController
metadata:
  name: invalid
spec:
  mpc:
    horizon: 5000                       # more than 2000 steps
    rateHz: 0                           # rate must be at least 1 Hz
    weights:
      state: [4, 4, 40, 4, 4, 3, 5]     # 7 values: 8 are needed
    constraints:
      thrust: {min: 16, max: 15.5}      # min must be below max
  slo:
    window: 0s                          # must be positive
