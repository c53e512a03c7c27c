# kind applies /kind/manifests/default-storage.yaml at cluster creation. The suite needs no
# volumes: a default StorageClass with no provisioner (and no image to pull) stands in.
apiVersion: storage.k8s.io/v1
kind: StorageClass
metadata:
  name: standard
  annotations:
    storageclass.kubernetes.io/is-default-class: "true"
provisioner: kubernetes.io/no-provisioner
volumeBindingMode: WaitForFirstConsumer
