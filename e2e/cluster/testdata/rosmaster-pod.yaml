# A ROS master in a hostNetwork pod, locked down as the operator's pods are.
apiVersion: v1
kind: Pod
metadata:
  name: rosmaster-smoke
  labels:
    app.kubernetes.io/name: rosmaster
spec:
  hostNetwork: true
  dnsPolicy: ClusterFirstWithHostNet
  automountServiceAccountToken: false
  terminationGracePeriodSeconds: 5
  securityContext:
    runAsNonRoot: true
    runAsUser: 65532
    runAsGroup: 65532
  containers:
  - name: rosmaster
    image: localhost/edge-mpc/rosmaster:0.1.0
    imagePullPolicy: IfNotPresent
    args: ["--core", "-p", "11311"]
    securityContext:
      readOnlyRootFilesystem: true
      allowPrivilegeEscalation: false
      capabilities:
        drop: ["ALL"]
    volumeMounts:
    - name: ros-home
      mountPath: /ros-home
    readinessProbe:
      tcpSocket:
        port: 11311
      periodSeconds: 2
  volumes:
  - name: ros-home
    emptyDir: {}
