# Least privilege: the operator reads its MpcControllers, writes their status, and owns
# the pods, ConfigMaps and ControllerRevisions it creates for them; it reads whether the
# nodes are Ready (a pod on a lost node is no standby) and which namespaces opted in; it records Events and holds one
# Lease in its own namespace for leader election.
apiVersion: v1
kind: ServiceAccount
metadata:
  name: edge-mpc-operator
  namespace: edge-mpc-system
---
apiVersion: rbac.authorization.k8s.io/v1
kind: ClusterRole
metadata:
  name: edge-mpc-operator
rules:
  - apiGroups: [edgempc.io]
    resources: [mpccontrollers]
    verbs: [get, list, watch]
  - apiGroups: [edgempc.io]
    resources: [mpccontrollers/status]
    verbs: [get, patch]
  - apiGroups: [""]
    resources: [pods, configmaps]
    verbs: [get, list, watch, create, patch, delete]
  - apiGroups: [""]
    resources: [nodes]
    verbs: [get, list, watch]
  # Which namespaces opted in (edgempc.io/controllers=enabled) and their Pod Security level.
  - apiGroups: [""]
    resources: [namespaces]
    verbs: [get, list, watch]
  - apiGroups: [apps]
    resources: [controllerrevisions]
    verbs: [get, list, watch, create, patch, delete]
  - apiGroups: [events.k8s.io]
    resources: [events]
    verbs: [create, patch]
---
apiVersion: rbac.authorization.k8s.io/v1
kind: ClusterRoleBinding
metadata:
  name: edge-mpc-operator
roleRef:
  apiGroup: rbac.authorization.k8s.io
  kind: ClusterRole
  name: edge-mpc-operator
subjects:
  - kind: ServiceAccount
    name: edge-mpc-operator
    namespace: edge-mpc-system
---
apiVersion: rbac.authorization.k8s.io/v1
kind: Role
metadata:
  name: edge-mpc-operator-leader-election
  namespace: edge-mpc-system
rules:
  - apiGroups: [coordination.k8s.io]
    resources: [leases]
    verbs: [get, list, watch, create, patch, update]
---
apiVersion: rbac.authorization.k8s.io/v1
kind: RoleBinding
metadata:
  name: edge-mpc-operator-leader-election
  namespace: edge-mpc-system
roleRef:
  apiGroup: rbac.authorization.k8s.io
  kind: Role
  name: edge-mpc-operator-leader-election
subjects:
  - kind: ServiceAccount
    name: edge-mpc-operator
    namespace: edge-mpc-system
---
# For people: the built-in view and edit roles (and admin, which includes edit) grant
# these by aggregation, so whoever may read a namespace can run `kubectl mpc status` and
# `history` (ControllerRevisions and Events are in view already), and whoever may edit it
# can pause, resume, promote, abort, retry and undo (annotations and the spec).
apiVersion: rbac.authorization.k8s.io/v1
kind: ClusterRole
metadata:
  name: edge-mpc-view
  labels:
    rbac.authorization.k8s.io/aggregate-to-view: "true"
rules:
  - apiGroups: [edgempc.io]
    resources: [mpccontrollers, mpccontrollers/status]
    verbs: [get, list, watch]
---
apiVersion: rbac.authorization.k8s.io/v1
kind: ClusterRole
metadata:
  name: edge-mpc-edit
  labels:
    rbac.authorization.k8s.io/aggregate-to-edit: "true"
rules:
  - apiGroups: [edgempc.io]
    resources: [mpccontrollers]
    verbs: [create, update, patch, delete]
