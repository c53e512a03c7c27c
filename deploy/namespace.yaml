apiVersion: v1
kind: Namespace
metadata:
  name: edge-mpc-system
  labels:
    app.kubernetes.io/name: edge-mpc
    pod-security.kubernetes.io/enforce: restricted
