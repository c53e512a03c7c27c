# Scrape targets for the prometheus-operator (kube-prometheus-stack picks PodMonitors
# by its release label: set `release` to your Helm release's name, or set
# prometheus.prometheusSpec.podMonitorSelectorNilUsesHelmValues=false).
#
# Neither the MPC pods nor the operator have a Service: both are scraped as pods. The
# `job` of each is set here, and the alerts (prometheusrule.yaml) and the dashboard
# select on it. No namespace is set: apply them where your Prometheus looks for monitors
# (kubectl apply -k deploy/monitoring/ -n monitoring); each selects its pods' namespaces.
---
# The MPC pods of every MpcController, in every namespace. They run with host
# networking: each serves /metrics on its own port, `spec.controller.metricsPort + slot`,
# declared as the container port named `http` (so the pod's IP is its node's). The
# relabelings turn the operator's pod labels (operator/src/desired.rs) into short
# target labels: mpccontroller, revision, slot, standby, and the node.
apiVersion: monitoring.coreos.com/v1
kind: PodMonitor
metadata:
  name: edge-mpc-controller
  labels:
    app.kubernetes.io/part-of: edge-mpc
    release: kube-prometheus-stack
spec:
  namespaceSelector:
    any: true
  selector:
    matchLabels:
      app.kubernetes.io/name: edge-mpc
      app.kubernetes.io/component: mpc
      app.kubernetes.io/managed-by: edge-mpc-operator
  podMetricsEndpoints:
    - port: http
      path: /metrics
      interval: 15s
      relabelings:
        - targetLabel: job
          replacement: edge-mpc-controller
        - sourceLabels: [__meta_kubernetes_pod_label_edgempc_io_mpccontroller]
          targetLabel: mpccontroller
        - sourceLabels: [__meta_kubernetes_pod_label_edgempc_io_revision]
          targetLabel: revision
        - sourceLabels: [__meta_kubernetes_pod_label_edgempc_io_slot]
          targetLabel: slot
        - sourceLabels: [__meta_kubernetes_pod_label_edgempc_io_standby]
          targetLabel: standby
        - sourceLabels: [__meta_kubernetes_pod_node_name]
          targetLabel: node
---
# The operator's replicas (deploy/operator.yaml: /metrics on the container port `http`,
# 8080). Both are scraped: only the leader reconciles, and edge_mpc_operator_leader
# says which one that is. honorLabels: the per-MpcController series
# (edge_mpc_operator_condition) carry the MpcController's own `namespace` label, which
# must win over the operator pod's namespace.
apiVersion: monitoring.coreos.com/v1
kind: PodMonitor
metadata:
  name: edge-mpc-operator
  labels:
    app.kubernetes.io/part-of: edge-mpc
    release: kube-prometheus-stack
spec:
  namespaceSelector:
    matchNames: [edge-mpc-system]
  selector:
    matchLabels:
      app.kubernetes.io/name: edge-mpc-operator
  podMetricsEndpoints:
    - port: http
      path: /metrics
      interval: 15s
      honorLabels: true
      relabelings:
        - targetLabel: job
          replacement: edge-mpc-operator
