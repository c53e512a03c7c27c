# Two replicas; leader election (Lease edge-mpc-operator) lets one reconcile at a time.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: edge-mpc-operator
  namespace: edge-mpc-system
  labels:
    app.kubernetes.io/name: edge-mpc-operator
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: edge-mpc-operator
  template:
    metadata:
      labels:
        app.kubernetes.io/name: edge-mpc-operator
    spec:
      serviceAccountName: edge-mpc-operator
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
        runAsGroup: 65532
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: operator
          image: localhost/edge-mpc/operator:0.1.0
          imagePullPolicy: IfNotPresent
          args: ["--http-addr", "0.0.0.0:8080"]
          env:
            - name: POD_NAME
              valueFrom: {fieldRef: {fieldPath: metadata.name}}
            - name: POD_NAMESPACE
              valueFrom: {fieldRef: {fieldPath: metadata.namespace}}
            - name: RUST_LOG
              value: info
            - name: EDGE_MPC_LOG_FORMAT
              value: json
          ports:
            - {name: http, containerPort: 8080, protocol: TCP}
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 5
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 10
          resources:
            requests: {cpu: 50m, memory: 64Mi}
            limits: {memory: 256Mi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: [ALL]}
