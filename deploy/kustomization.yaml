# kubectl apply -k deploy/   (the CRD comes from crds/, generated from the Rust types)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../crds
  - namespace.yaml
  - rbac.yaml
  - operator.yaml
