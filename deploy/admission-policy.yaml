# Admission rules for MpcControllers (Kubernetes 1.30+, no webhook server): an
# MpcController gets a host-network pod from the operator, so who may create one must not
# thereby run an image of their choosing on a node's network, or reach the control plane.
#
#   kubectl apply -f deploy/admission-policy.yaml
#
# The ConfigMap edge-mpc-admission (namespace edge-mpc-system) holds the settings:
#   allowedImages      comma-separated repositories (no tag); one ending in / allows every
#                      repository below it (registry.example/edge/)
#   allowControlPlane  "true" lets MpcControllers tolerate or select control-plane nodes
# The operator checks the same rules again with the same settings (its flags
# --allowed-images and --allow-control-plane), so a cluster without this policy is not open.
apiVersion: admissionregistration.k8s.io/v1
kind: ValidatingAdmissionPolicy
metadata:
  name: edge-mpc-controllers
spec:
  failurePolicy: Fail
  paramKind:
    apiVersion: v1
    kind: ConfigMap
  matchConstraints:
    resourceRules:
      - apiGroups: [edgempc.io]
        apiVersions: ["*"]
        operations: [CREATE, UPDATE]
        resources: [mpccontrollers]
  variables:
    - name: allowed
      expression: "('allowedImages' in params.data ? params.data.allowedImages : '').split(',').map(a, a.trim()).filter(a, a != '')"
    - name: images
      expression: "[object.spec.controller.image, object.spec.rosMaster.image]"
    - name: disallowed
      # The repository of an image: without @digest, and without :tag after the last /.
      expression: >-
        variables.images.filter(i,
          !variables.allowed.exists(a,
            a.endsWith('/')
              ? i.split('@')[0].startsWith(a)
              : (i.split('@')[0].lastIndexOf(':') > i.split('@')[0].lastIndexOf('/')
                  ? i.split('@')[0].substring(0, i.split('@')[0].lastIndexOf(':'))
                  : i.split('@')[0]) == a))
    - name: controlPlaneAllowed
      expression: "'allowControlPlane' in params.data && params.data.allowControlPlane == 'true'"
    - name: controlPlaneKeys
      expression: "['node-role.kubernetes.io/control-plane', 'node-role.kubernetes.io/master']"
  validations:
    - expression: "size(variables.disallowed) == 0"
      messageExpression: >-
        'image ' + variables.disallowed.join(', ') + ' is not allowed: the operator runs only the repositories ' +
        variables.allowed.join(', ') + ' (ConfigMap edge-mpc-system/edge-mpc-admission, key allowedImages, set by a cluster admin)'
      reason: Forbidden
    - expression: >-
        variables.controlPlaneAllowed || !has(object.spec.controller.tolerations) ||
        object.spec.controller.tolerations.all(t,
          !(has(t.key) && t.key in variables.controlPlaneKeys) &&
          !(has(t.operator) && t.operator == 'Exists' && (!has(t.key) || t.key == '')))
      message: >-
        spec.controller.tolerations must not tolerate the control-plane taints (node-role.kubernetes.io/control-plane,
        or operator Exists without a key, which tolerates every taint): MpcController pods run on edge nodes;
        a cluster admin allows it with allowControlPlane in ConfigMap edge-mpc-system/edge-mpc-admission
      reason: Forbidden
    - expression: >-
        variables.controlPlaneAllowed ||
        ((!has(object.spec.controller.nodeSelector) ||
          !variables.controlPlaneKeys.exists(k, k in object.spec.controller.nodeSelector)) &&
         (!has(object.spec.controller.affinity) || !has(object.spec.controller.affinity.nodeAffinity) ||
          !has(object.spec.controller.affinity.nodeAffinity.requiredDuringSchedulingIgnoredDuringExecution) ||
          object.spec.controller.affinity.nodeAffinity.requiredDuringSchedulingIgnoredDuringExecution.nodeSelectorTerms.all(term,
            !has(term.matchExpressions) || term.matchExpressions.all(e, !(e.key in variables.controlPlaneKeys)))))
      message: >-
        spec.controller.nodeSelector and affinity must not select control-plane nodes (node-role.kubernetes.io/control-plane):
        MpcController pods run on edge nodes; a cluster admin allows it with allowControlPlane in ConfigMap
        edge-mpc-system/edge-mpc-admission
      reason: Forbidden
---
apiVersion: admissionregistration.k8s.io/v1
kind: ValidatingAdmissionPolicyBinding
metadata:
  name: edge-mpc-controllers
spec:
  policyName: edge-mpc-controllers
  validationActions: [Deny]
  paramRef:
    name: edge-mpc-admission
    namespace: edge-mpc-system
    parameterNotFoundAction: Deny
---
apiVersion: v1
kind: ConfigMap
metadata:
  name: edge-mpc-admission
  namespace: edge-mpc-system
data:
  allowedImages: localhost/edge-mpc/controller, localhost/edge-mpc/rosmaster
  allowControlPlane: "false"
