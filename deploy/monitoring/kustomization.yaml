# Monitoring of edge-mpc, for a cluster that runs the prometheus-operator (for example
# kube-prometheus-stack); deploy/ does not include it, since it needs that operator's CRDs.
#   kubectl apply -k deploy/monitoring/ -n monitoring
# No namespace is set here: everything goes to the namespace given with -n (the one your
# Prometheus and Grafana's dashboard sidecar watch). README.md beside this file.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - podmonitor.yaml
  - prometheusrule.yaml
configMapGenerator:
  # Grafana's dashboard sidecar (kube-prometheus-stack: grafana.sidecar.dashboards) loads
  # ConfigMaps with this label.
  - name: edge-mpc-grafana-dashboard
    files:
      - grafana-dashboard.json
    options:
      disableNameSuffixHash: true
      labels:
        grafana_dashboard: "1"
