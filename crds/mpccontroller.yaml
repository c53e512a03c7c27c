apiVersion: apiextensions.k8s.io/v1
kind: CustomResourceDefinition
metadata:
  name: mpccontrollers.edgempc.io
spec:
  group: edgempc.io
  names:
    categories:
    - edgempc
    kind: MpcController
    plural: mpccontrollers
    shortNames:
    - mpc
    singular: mpccontroller
  scope: Namespaced
  versions:
  - additionalPrinterColumns:
    - jsonPath: .status.conditions[?(@.type=="Ready")].status
      name: Ready
      type: string
    - jsonPath: .spec.mpc.horizon
      name: Horizon
      type: integer
    - description: control rate in Hz
      jsonPath: .spec.mpc.rateHz
      name: Rate
      type: number
    - description: p99 execution time of one control step
      jsonPath: .status.latency.execution.p99
      name: Exec-P99
      type: string
    - description: the revision whose controller commands the UAV
      jsonPath: .status.currentRevision
      name: Revision
      type: string
    - description: a revision running beside it in shadow (pre-flight, or the previous one kept for a hand-back)
      jsonPath: .status.shadowRevision
      name: Shadow
      type: string
    - description: the last revision that met its SLOs
      jsonPath: .status.stableRevision
      name: Stable
      priority: 1
      type: string
    - description: whether a hot standby is armed to take command if the commander dies
      jsonPath: .status.conditions[?(@.type=="StandbyReady")].status
      name: Standby
      priority: 1
      type: string
    - jsonPath: .status.phase
      name: Phase
      priority: 1
      type: string
    - jsonPath: .metadata.creationTimestamp
      name: Age
      type: date
    name: v1alpha1
    schema:
      openAPIV3Schema:
        description: Auto-generated derived type for MpcControllerSpec via `CustomResource`
        properties:
          spec:
            description: |-
              A model predictive controller for one UAV, run on the edge: a ROS master pod and an
              MPC pod with host networking, rolled back to the last good configuration when its
              latency objectives are breached.
            properties:
              controller:
                default:
                  image: localhost/edge-mpc/controller:0.1.0
                  imagePullPolicy: IfNotPresent
                  logLevel: info
                  metricsPort: 9100
                  staleStateAfter: 100ms
                description: 'The MPC pod: image, resources, placement and ports.'
                properties:
                  affinity:
                    description: Affinity of the MPC pod.
                    nullable: true
                    properties:
                      nodeAffinity:
                        description: Describes node affinity scheduling rules for the pod.
                        properties:
                          preferredDuringSchedulingIgnoredDuringExecution:
                            description: The scheduler will prefer to schedule pods to nodes that satisfy the affinity expressions specified by this field, but it may choose a node that violates one or more of the expressions. The node that is most preferred is the one with the greatest sum of weights, i.e. for each node that meets all of the scheduling requirements (resource request, requiredDuringScheduling affinity expressions, etc.), compute a sum by iterating through the elements of this field and adding "weight" to the sum if the node matches the corresponding matchExpressions; the node(s) with the highest sum are the most preferred.
                            items:
                              description: An empty preferred scheduling term matches all objects with implicit weight 0 (i.e. it's a no-op). A null preferred scheduling term matches no objects (i.e. is also a no-op).
                              properties:
                                preference:
                                  description: A node selector term, associated with the corresponding weight.
                                  properties:
                                    matchExpressions:
                                      description: A list of node selector requirements by node's labels.
                                      items:
                                        description: A node selector requirement is a selector that contains values, a key, and an operator that relates the key and values.
                                        properties:
                                          key:
                                            description: The label key that the selector applies to.
                                            type: string
                                          operator:
                                            description: Represents a key's relationship to a set of values. Valid operators are In, NotIn, Exists, DoesNotExist. Gt, and Lt.
                                            type: string
                                          values:
                                            description: An array of string values. If the operator is In or NotIn, the values array must be non-empty. If the operator is Exists or DoesNotExist, the values array must be empty. If the operator is Gt or Lt, the values array must have a single element, which will be interpreted as an integer. This array is replaced during a strategic merge patch.
                                            items:
                                              type: string
                                            type: array
                                        required:
                                        - key
                                        - operator
                                        type: object
                                      type: array
                                    matchFields:
                                      description: A list of node selector requirements by node's fields.
                                      items:
                                        description: A node selector requirement is a selector that contains values, a key, and an operator that relates the key and values.
                                        properties:
                                          key:
                                            description: The label key that the selector applies to.
                                            type: string
                                          operator:
                                            description: Represents a key's relationship to a set of values. Valid operators are In, NotIn, Exists, DoesNotExist. Gt, and Lt.
                                            type: string
                                          values:
                                            description: An array of string values. If the operator is In or NotIn, the values array must be non-empty. If the operator is Exists or DoesNotExist, the values array must be empty. If the operator is Gt or Lt, the values array must have a single element, which will be interpreted as an integer. This array is replaced during a strategic merge patch.
                                            items:
                                              type: string
                                            type: array
                                        required:
                                        - key
                                        - operator
                                        type: object
                                      type: array
                                  type: object
                                weight:
                                  description: Weight associated with matching the corresponding nodeSelectorTerm, in the range 1-100.
                                  format: int32
                                  type: integer
                              required:
                              - preference
                              - weight
                              type: object
                            type: array
                          requiredDuringSchedulingIgnoredDuringExecution:
                            description: If the affinity requirements specified by this field are not met at scheduling time, the pod will not be scheduled onto the node. If the affinity requirements specified by this field cease to be met at some point during pod execution (e.g. due to an update), the system may or may not try to eventually evict the pod from its node.
                            properties:
                              nodeSelectorTerms:
                                description: Required. A list of node selector terms. The terms are ORed.
                                items:
                                  description: A null or empty node selector term matches no objects. The requirements of them are ANDed. The TopologySelectorTerm type implements a subset of the NodeSelectorTerm.
                                  properties:
                                    matchExpressions:
                                      description: A list of node selector requirements by node's labels.
                                      items:
                                        description: A node selector requirement is a selector that contains values, a key, and an operator that relates the key and values.
                                        properties:
                                          key:
                                            description: The label key that the selector applies to.
                                            type: string
                                          operator:
                                            description: Represents a key's relationship to a set of values. Valid operators are In, NotIn, Exists, DoesNotExist. Gt, and Lt.
                                            type: string
                                          values:
                                            description: An array of string values. If the operator is In or NotIn, the values array must be non-empty. If the operator is Exists or DoesNotExist, the values array must be empty. If the operator is Gt or Lt, the values array must have a single element, which will be interpreted as an integer. This array is replaced during a strategic merge patch.
                                            items:
                                              type: string
                                            type: array
                                        required:
                                        - key
                                        - operator
                                        type: object
                                      type: array
                                    matchFields:
                                      description: A list of node selector requirements by node's fields.
                                      items:
                                        description: A node selector requirement is a selector that contains values, a key, and an operator that relates the key and values.
                                        properties:
                                          key:
                                            description: The label key that the selector applies to.
                                            type: string
                                          operator:
                                            description: Represents a key's relationship to a set of values. Valid operators are In, NotIn, Exists, DoesNotExist. Gt, and Lt.
                                            type: string
                                          values:
                                            description: An array of string values. If the operator is In or NotIn, the values array must be non-empty. If the operator is Exists or DoesNotExist, the values array must be empty. If the operator is Gt or Lt, the values array must have a single element, which will be interpreted as an integer. This array is replaced during a strategic merge patch.
                                            items:
                                              type: string
                                            type: array
                                        required:
                                        - key
                                        - operator
                                        type: object
                                      type: array
                                  type: object
                                type: array
                            required:
                            - nodeSelectorTerms
                            type: object
                        type: object
                      podAffinity:
                        description: Describes pod affinity scheduling rules (e.g. co-locate this pod in the same node, zone, etc. as some other pod(s)).
                        properties:
                          preferredDuringSchedulingIgnoredDuringExecution:
                            description: The scheduler will prefer to schedule pods to nodes that satisfy the affinity expressions specified by this field, but it may choose a node that violates one or more of the expressions. The node that is most preferred is the one with the greatest sum of weights, i.e. for each node that meets all of the scheduling requirements (resource request, requiredDuringScheduling affinity expressions, etc.), compute a sum by iterating through the elements of this field and adding "weight" to the sum if the node has pods which matches the corresponding podAffinityTerm; the node(s) with the highest sum are the most preferred.
                            items:
                              description: The weights of all of the matched WeightedPodAffinityTerm fields are added per-node to find the most preferred node(s)
                              properties:
                                podAffinityTerm:
                                  description: Required. A pod affinity term, associated with the corresponding weight.
                                  properties:
                                    labelSelector:
                                      description: A label query over a set of resources, in this case pods. If it's null, this PodAffinityTerm matches with no Pods.
                                      properties:
                                        matchExpressions:
                                          description: matchExpressions is a list of label selector requirements. The requirements are ANDed.
                                          items:
                                            description: A label selector requirement is a selector that contains values, a key, and an operator that relates the key and values.
                                            properties:
                                              key:
                                                description: key is the label key that the selector applies to.
                                                type: string
                                              operator:
                                                description: operator represents a key's relationship to a set of values. Valid operators are In, NotIn, Exists and DoesNotExist.
                                                type: string
                                              values:
                                                description: values is an array of string values. If the operator is In or NotIn, the values array must be non-empty. If the operator is Exists or DoesNotExist, the values array must be empty. This array is replaced during a strategic merge patch.
                                                items:
                                                  type: string
                                                type: array
                                            required:
                                            - key
                                            - operator
                                            type: object
                                          type: array
                                        matchLabels:
                                          additionalProperties:
                                            type: string
                                          description: matchLabels is a map of {key,value} pairs. A single {key,value} in the matchLabels map is equivalent to an element of matchExpressions, whose key field is "key", the operator is "In", and the values array contains only "value". The requirements are ANDed.
                                          type: object
                                      type: object
                                    matchLabelKeys:
                                      description: MatchLabelKeys is a set of pod label keys to select which pods will be taken into consideration. The keys are used to lookup values from the incoming pod labels, those key-value labels are merged with `labelSelector` as `key in (value)` to select the group of existing pods which pods will be taken into consideration for the incoming pod's pod (anti) affinity. Keys that don't exist in the incoming pod labels will be ignored. The default value is empty. The same key is forbidden to exist in both matchLabelKeys and labelSelector. Also, matchLabelKeys cannot be set when labelSelector isn't set.
                                      items:
                                        type: string
                                      type: array
                                    mismatchLabelKeys:
                                      description: MismatchLabelKeys is a set of pod label keys to select which pods will be taken into consideration. The keys are used to lookup values from the incoming pod labels, those key-value labels are merged with `labelSelector` as `key notin (value)` to select the group of existing pods which pods will be taken into consideration for the incoming pod's pod (anti) affinity. Keys that don't exist in the incoming pod labels will be ignored. The default value is empty. The same key is forbidden to exist in both mismatchLabelKeys and labelSelector. Also, mismatchLabelKeys cannot be set when labelSelector isn't set.
                                      items:
                                        type: string
                                      type: array
                                    namespaceSelector:
                                      description: A label query over the set of namespaces that the term applies to. The term is applied to the union of the namespaces selected by this field and the ones listed in the namespaces field. null selector and null or empty namespaces list means "this pod's namespace". An empty selector ({}) matches all namespaces.
                                      properties:
                                        matchExpressions:
                                          description: matchExpressions is a list of label selector requirements. The requirements are ANDed.
                                          items:
                                            description: A label selector requirement is a selector that contains values, a key, and an operator that relates the key and values.
                                            properties:
                                              key:
                                                description: key is the label key that the selector applies to.
                                                type: string
                                              operator:
                                                description: operator represents a key's relationship to a set of values. Valid operators are In, NotIn, Exists and DoesNotExist.
                                                type: string
                                              values:
                                                description: values is an array of string values. If the operator is In or NotIn, the values array must be non-empty. If the operator is Exists or DoesNotExist, the values array must be empty. This array is replaced during a strategic merge patch.
                                                items:
                                                  type: string
                                                type: array
                                            required:
                                            - key
                                            - operator
                                            type: object
                                          type: array
                                        matchLabels:
                                          additionalProperties:
                                            type: string
                                          description: matchLabels is a map of {key,value} pairs. A single {key,value} in the matchLabels map is equivalent to an element of matchExpressions, whose key field is "key", the operator is "In", and the values array contains only "value". The requirements are ANDed.
                                          type: object
                                      type: object
                                    namespaces:
                                      description: namespaces specifies a static list of namespace names that the term applies to. The term is applied to the union of the namespaces listed in this field and the ones selected by namespaceSelector. null or empty namespaces list and null namespaceSelector means "this pod's namespace".
                                      items:
                                        type: string
                                      type: array
                                    topologyKey:
                                      description: This pod should be co-located (affinity) or not co-located (anti-affinity) with the pods matching the labelSelector in the specified namespaces, where co-located is defined as running on a node whose value of the label with key topologyKey matches that of any node on which any of the selected pods is running. Empty topologyKey is not allowed.
                                      type: string
                                  required:
                                  - topologyKey
                                  type: object
                                weight:
                                  description: weight associated with matching the corresponding podAffinityTerm, in the range 1-100.
                                  format: int32
                                  type: integer
                              required:
                              - podAffinityTerm
                              - weight
                              type: object
                            type: array
                          requiredDuringSchedulingIgnoredDuringExecution:
                            description: If the affinity requirements specified by this field are not met at scheduling time, the pod will not be scheduled onto the node. If the affinity requirements specified by this field cease to be met at some point during pod execution (e.g. due to a pod label update), the system may or may not try to eventually evict the pod from its node. When there are multiple elements, the lists of nodes corresponding to each podAffinityTerm are intersected, i.e. all terms must be satisfied.
                            items:
                              description: Defines a set of pods (namely those matching the labelSelector relative to the given namespace(s)) that this pod should be co-located (affinity) or not co-located (anti-affinity) with, where co-located is defined as running on a node whose value of the label with key <topologyKey> matches that of any node on which a pod of the set of pods is running
                              properties:
                                labelSelector:
                                  description: A label query over a set of resources, in this case pods. If it's null, this PodAffinityTerm matches with no Pods.
                                  properties:
                                    matchExpressions:
                                      description: matchExpressions is a list of label selector requirements. The requirements are ANDed.
                                      items:
                                        description: A label selector requirement is a selector that contains values, a key, and an operator that relates the key and values.
                                        properties:
                                          key:
                                            description: key is the label key that the selector applies to.
                                            type: string
                                          operator:
                                            description: operator represents a key's relationship to a set of values. Valid operators are In, NotIn, Exists and DoesNotExist.
                                            type: string
                                          values:
                                            description: values is an array of string values. If the operator is In or NotIn, the values array must be non-empty. If the operator is Exists or DoesNotExist, the values array must be empty. This array is replaced during a strategic merge patch.
                                            items:
                                              type: string
                                            type: array
                                        required:
                                        - key
                                        - operator
                                        type: object
                                      type: array
                                    matchLabels:
                                      additionalProperties:
                                        type: string
                                      description: matchLabels is a map of {key,value} pairs. A single {key,value} in the matchLabels map is equivalent to an element of matchExpressions, whose key field is "key", the operator is "In", and the values array contains only "value". The requirements are ANDed.
                                      type: object
                                  type: object
                                matchLabelKeys:
                                  description: MatchLabelKeys is a set of pod label keys to select which pods will be taken into consideration. The keys are used to lookup values from the incoming pod labels, those key-value labels are merged with `labelSelector` as `key in (value)` to select the group of existing pods which pods will be taken into consideration for the incoming pod's pod (anti) affinity. Keys that don't exist in the incoming pod labels will be ignored. The default value is empty. The same key is forbidden to exist in both matchLabelKeys and labelSelector. Also, matchLabelKeys cannot be set when labelSelector isn't set.
                                  items:
                                    type: string
                                  type: array
                                mismatchLabelKeys:
                                  description: MismatchLabelKeys is a set of pod label keys to select which pods will be taken into consideration. The keys are used to lookup values from the incoming pod labels, those key-value labels are merged with `labelSelector` as `key notin (value)` to select the group of existing pods which pods will be taken into consideration for the incoming pod's pod (anti) affinity. Keys that don't exist in the incoming pod labels will be ignored. The default value is empty. The same key is forbidden to exist in both mismatchLabelKeys and labelSelector. Also, mismatchLabelKeys cannot be set when labelSelector isn't set.
                                  items:
                                    type: string
                                  type: array
                                namespaceSelector:
                                  description: A label query over the set of namespaces that the term applies to. The term is applied to the union of the namespaces selected by this field and the ones listed in the namespaces field. null selector and null or empty namespaces list means "this pod's namespace". An empty selector ({}) matches all namespaces.
                                  properties:
                                    matchExpressions:
                                      description: matchExpressions is a list of label selector requirements. The requirements are ANDed.
                                      items:
                                        description: A label selector requirement is a selector that contains values, a key, and an operator that relates the key and values.
                                        properties:
                                          key:
                                            description: key is the label key that the selector applies to.
                                            type: string
                                          operator:
                                            description: operator represents a key's relationship to a set of values. Valid operators are In, NotIn, Exists and DoesNotExist.
                                            type: string
                                          values:
                                            description: values is an array of string values. If the operator is In or NotIn, the values array must be non-empty. If the operator is Exists or DoesNotExist, the values array must be empty. This array is replaced during a strategic merge patch.
                                            items:
                                              type: string
                                            type: array
                                        required:
                                        - key
                                        - operator
                                        type: object
                                      type: array
                                    matchLabels:
                                      additionalProperties:
                                        type: string
                                      description: matchLabels is a map of {key,value} pairs. A single {key,value} in the matchLabels map is equivalent to an element of matchExpressions, whose key field is "key", the operator is "In", and the values array contains only "value". The requirements are ANDed.
                                      type: object
                                  type: object
                                namespaces:
                                  description: namespaces specifies a static list of namespace names that the term applies to. The term is applied to the union of the namespaces listed in this field and the ones selected by namespaceSelector. null or empty namespaces list and null namespaceSelector means "this pod's namespace".
                                  items:
                                    type: string
                                  type: array
                                topologyKey:
                                  description: This pod should be co-located (affinity) or not co-located (anti-affinity) with the pods matching the labelSelector in the specified namespaces, where co-located is defined as running on a node whose value of the label with key topologyKey matches that of any node on which any of the selected pods is running. Empty topologyKey is not allowed.
                                  type: string
                              required:
                              - topologyKey
                              type: object
                            type: array
                        type: object
                      podAntiAffinity:
                        description: Describes pod anti-affinity scheduling rules (e.g. avoid putting this pod in the same node, zone, etc. as some other pod(s)).
                        properties:
                          preferredDuringSchedulingIgnoredDuringExecution:
                            description: The scheduler will prefer to schedule pods to nodes that satisfy the anti-affinity expressions specified by this field, but it may choose a node that violates one or more of the expressions. The node that is most preferred is the one with the greatest sum of weights, i.e. for each node that meets all of the scheduling requirements (resource request, requiredDuringScheduling anti-affinity expressions, etc.), compute a sum by iterating through the elements of this field and subtracting "weight" from the sum if the node has pods which matches the corresponding podAffinityTerm; the node(s) with the highest sum are the most preferred.
                            items:
                              description: The weights of all of the matched WeightedPodAffinityTerm fields are added per-node to find the most preferred node(s)
                              properties:
                                podAffinityTerm:
                                  description: Required. A pod affinity term, associated with the corresponding weight.
                                  properties:
                                    labelSelector:
                                      description: A label query over a set of resources, in this case pods. If it's null, this PodAffinityTerm matches with no Pods.
                                      properties:
                                        matchExpressions:
                                          description: matchExpressions is a list of label selector requirements. The requirements are ANDed.
                                          items:
                                            description: A label selector requirement is a selector that contains values, a key, and an operator that relates the key and values.
                                            properties:
                                              key:
                                                description: key is the label key that the selector applies to.
                                                type: string
                                              operator:
                                                description: operator represents a key's relationship to a set of values. Valid operators are In, NotIn, Exists and DoesNotExist.
                                                type: string
                                              values:
                                                description: values is an array of string values. If the operator is In or NotIn, the values array must be non-empty. If the operator is Exists or DoesNotExist, the values array must be empty. This array is replaced during a strategic merge patch.
                                                items:
                                                  type: string
                                                type: array
                                            required:
                                            - key
                                            - operator
                                            type: object
                                          type: array
                                        matchLabels:
                                          additionalProperties:
                                            type: string
                                          description: matchLabels is a map of {key,value} pairs. A single {key,value} in the matchLabels map is equivalent to an element of matchExpressions, whose key field is "key", the operator is "In", and the values array contains only "value". The requirements are ANDed.
                                          type: object
                                      type: object
                                    matchLabelKeys:
                                      description: MatchLabelKeys is a set of pod label keys to select which pods will be taken into consideration. The keys are used to lookup values from the incoming pod labels, those key-value labels are merged with `labelSelector` as `key in (value)` to select the group of existing pods which pods will be taken into consideration for the incoming pod's pod (anti) affinity. Keys that don't exist in the incoming pod labels will be ignored. The default value is empty. The same key is forbidden to exist in both matchLabelKeys and labelSelector. Also, matchLabelKeys cannot be set when labelSelector isn't set.
                                      items:
                                        type: string
                                      type: array
                                    mismatchLabelKeys:
                                      description: MismatchLabelKeys is a set of pod label keys to select which pods will be taken into consideration. The keys are used to lookup values from the incoming pod labels, those key-value labels are merged with `labelSelector` as `key notin (value)` to select the group of existing pods which pods will be taken into consideration for the incoming pod's pod (anti) affinity. Keys that don't exist in the incoming pod labels will be ignored. The default value is empty. The same key is forbidden to exist in both mismatchLabelKeys and labelSelector. Also, mismatchLabelKeys cannot be set when labelSelector isn't set.
                                      items:
                                        type: string
                                      type: array
                                    namespaceSelector:
                                      description: A label query over the set of namespaces that the term applies to. The term is applied to the union of the namespaces selected by this field and the ones listed in the namespaces field. null selector and null or empty namespaces list means "this pod's namespace". An empty selector ({}) matches all namespaces.
                                      properties:
                                        matchExpressions:
                                          description: matchExpressions is a list of label selector requirements. The requirements are ANDed.
                                          items:
                                            description: A label selector requirement is a selector that contains values, a key, and an operator that relates the key and values.
                                            properties:
                                              key:
                                                description: key is the label key that the selector applies to.
                                                type: string
                                              operator:
                                                description: operator represents a key's relationship to a set of values. Valid operators are In, NotIn, Exists and DoesNotExist.
                                                type: string
                                              values:
                                                description: values is an array of string values. If the operator is In or NotIn, the values array must be non-empty. If the operator is Exists or DoesNotExist, the values array must be empty. This array is replaced during a strategic merge patch.
                                                items:
                                                  type: string
                                                type: array
                                            required:
                                            - key
                                            - operator
                                            type: object
                                          type: array
                                        matchLabels:
                                          additionalProperties:
                                            type: string
                                          description: matchLabels is a map of {key,value} pairs. A single {key,value} in the matchLabels map is equivalent to an element of matchExpressions, whose key field is "key", the operator is "In", and the values array contains only "value". The requirements are ANDed.
                                          type: object
                                      type: object
                                    namespaces:
                                      description: namespaces specifies a static list of namespace names that the term applies to. The term is applied to the union of the namespaces listed in this field and the ones selected by namespaceSelector. null or empty namespaces list and null namespaceSelector means "this pod's namespace".
                                      items:
                                        type: string
                                      type: array
                                    topologyKey:
                                      description: This pod should be co-located (affinity) or not co-located (anti-affinity) with the pods matching the labelSelector in the specified namespaces, where co-located is defined as running on a node whose value of the label with key topologyKey matches that of any node on which any of the selected pods is running. Empty topologyKey is not allowed.
                                      type: string
                                  required:
                                  - topologyKey
                                  type: object
                                weight:
                                  description: weight associated with matching the corresponding podAffinityTerm, in the range 1-100.
                                  format: int32
                                  type: integer
                              required:
                              - podAffinityTerm
                              - weight
                              type: object
                            type: array
                          requiredDuringSchedulingIgnoredDuringExecution:
                            description: If the anti-affinity requirements specified by this field are not met at scheduling time, the pod will not be scheduled onto the node. If the anti-affinity requirements specified by this field cease to be met at some point during pod execution (e.g. due to a pod label update), the system may or may not try to eventually evict the pod from its node. When there are multiple elements, the lists of nodes corresponding to each podAffinityTerm are intersected, i.e. all terms must be satisfied.
                            items:
                              description: Defines a set of pods (namely those matching the labelSelector relative to the given namespace(s)) that this pod should be co-located (affinity) or not co-located (anti-affinity) with, where co-located is defined as running on a node whose value of the label with key <topologyKey> matches that of any node on which a pod of the set of pods is running
                              properties:
                                labelSelector:
                                  description: A label query over a set of resources, in this case pods. If it's null, this PodAffinityTerm matches with no Pods.
                                  properties:
                                    matchExpressions:
                                      description: matchExpressions is a list of label selector requirements. The requirements are ANDed.
                                      items:
                                        description: A label selector requirement is a selector that contains values, a key, and an operator that relates the key and values.
                                        properties:
                                          key:
                                            description: key is the label key that the selector applies to.
                                            type: string
                                          operator:
                                            description: operator represents a key's relationship to a set of values. Valid operators are In, NotIn, Exists and DoesNotExist.
                                            type: string
                                          values:
                                            description: values is an array of string values. If the operator is In or NotIn, the values array must be non-empty. If the operator is Exists or DoesNotExist, the values array must be empty. This array is replaced during a strategic merge patch.
                                            items:
                                              type: string
                                            type: array
                                        required:
                                        - key
                                        - operator
                                        type: object
                                      type: array
                                    matchLabels:
                                      additionalProperties:
                                        type: string
                                      description: matchLabels is a map of {key,value} pairs. A single {key,value} in the matchLabels map is equivalent to an element of matchExpressions, whose key field is "key", the operator is "In", and the values array contains only "value". The requirements are ANDed.
                                      type: object
                                  type: object
                                matchLabelKeys:
                                  description: MatchLabelKeys is a set of pod label keys to select which pods will be taken into consideration. The keys are used to lookup values from the incoming pod labels, those key-value labels are merged with `labelSelector` as `key in (value)` to select the group of existing pods which pods will be taken into consideration for the incoming pod's pod (anti) affinity. Keys that don't exist in the incoming pod labels will be ignored. The default value is empty. The same key is forbidden to exist in both matchLabelKeys and labelSelector. Also, matchLabelKeys cannot be set when labelSelector isn't set.
                                  items:
                                    type: string
                                  type: array
                                mismatchLabelKeys:
                                  description: MismatchLabelKeys is a set of pod label keys to select which pods will be taken into consideration. The keys are used to lookup values from the incoming pod labels, those key-value labels are merged with `labelSelector` as `key notin (value)` to select the group of existing pods which pods will be taken into consideration for the incoming pod's pod (anti) affinity. Keys that don't exist in the incoming pod labels will be ignored. The default value is empty. The same key is forbidden to exist in both mismatchLabelKeys and labelSelector. Also, mismatchLabelKeys cannot be set when labelSelector isn't set.
                                  items:
                                    type: string
                                  type: array
                                namespaceSelector:
                                  description: A label query over the set of namespaces that the term applies to. The term is applied to the union of the namespaces selected by this field and the ones listed in the namespaces field. null selector and null or empty namespaces list means "this pod's namespace". An empty selector ({}) matches all namespaces.
                                  properties:
                                    matchExpressions:
                                      description: matchExpressions is a list of label selector requirements. The requirements are ANDed.
                                      items:
                                        description: A label selector requirement is a selector that contains values, a key, and an operator that relates the key and values.
                                        properties:
                                          key:
                                            description: key is the label key that the selector applies to.
                                            type: string
                                          operator:
                                            description: operator represents a key's relationship to a set of values. Valid operators are In, NotIn, Exists and DoesNotExist.
                                            type: string
                                          values:
                                            description: values is an array of string values. If the operator is In or NotIn, the values array must be non-empty. If the operator is Exists or DoesNotExist, the values array must be empty. This array is replaced during a strategic merge patch.
                                            items:
                                              type: string
                                            type: array
                                        required:
                                        - key
                                        - operator
                                        type: object
                                      type: array
                                    matchLabels:
                                      additionalProperties:
                                        type: string
                                      description: matchLabels is a map of {key,value} pairs. A single {key,value} in the matchLabels map is equivalent to an element of matchExpressions, whose key field is "key", the operator is "In", and the values array contains only "value". The requirements are ANDed.
                                      type: object
                                  type: object
                                namespaces:
                                  description: namespaces specifies a static list of namespace names that the term applies to. The term is applied to the union of the namespaces listed in this field and the ones selected by namespaceSelector. null or empty namespaces list and null namespaceSelector means "this pod's namespace".
                                  items:
                                    type: string
                                  type: array
                                topologyKey:
                                  description: This pod should be co-located (affinity) or not co-located (anti-affinity) with the pods matching the labelSelector in the specified namespaces, where co-located is defined as running on a node whose value of the label with key topologyKey matches that of any node on which any of the selected pods is running. Empty topologyKey is not allowed.
                                  type: string
                              required:
                              - topologyKey
                              type: object
                            type: array
                        type: object
                    type: object
                  image:
                    default: localhost/edge-mpc/controller:0.1.0
                    description: Image of the MPC controller.
                    minLength: 1
                    type: string
                  imagePullPolicy:
                    default: IfNotPresent
                    description: Image pull policy; IfNotPresent suits images imported into the node without a registry.
                    enum:
                    - Always
                    - IfNotPresent
                    - Never
                    type: string
                  logLevel:
                    default: info
                    description: Log filter of the controller (RUST_LOG syntax), for example info or edge_mpc_controller=debug.
                    type: string
                  metricsPort:
                    default: 9100
                    description: Port of the controller's HTTP server (/metrics, /status, /healthz, /readyz) on the node's network.
                    format: uint16
                    maximum: 65535.0
                    minimum: 1024.0
                    type: integer
                  nodeSelector:
                    additionalProperties:
                      type: string
                    description: |-
                      Node labels the MPC pod must be scheduled on. The managed ROS master takes them (and
                      the tolerations) when it is made; a later change moves the MPC pods only, each
                      pre-flown on its new node and handed over: a live migration.
                    nullable: true
                    type: object
                  resources:
                    description: |-
                      Compute resources. Requests equal to limits give the pod the Guaranteed QoS class,
                      which keeps the control loop's CPU from being taken by best-effort pods.
                    nullable: true
                    properties:
                      claims:
                        description: |-
                          Claims lists the names of resources, defined in spec.resourceClaims, that are used by this container.

                          This field depends on the DynamicResourceAllocation feature gate.

                          This field is immutable. It can only be set for containers.
                        items:
                          description: ResourceClaim references one entry in PodSpec.ResourceClaims.
                          properties:
                            name:
                              description: Name must match the name of one entry in pod.spec.resourceClaims of the Pod where this field is used. It makes that resource available inside a container.
                              type: string
                            request:
                              description: Request is the name chosen for a request in the referenced claim. If empty, everything from the claim is made available, otherwise only the result of this request.
                              type: string
                          required:
                          - name
                          type: object
                        type: array
                      limits:
                        additionalProperties:
                          description: "Quantity is a fixed-point representation of a number. It provides convenient marshaling/unmarshaling in JSON and YAML, in addition to String() and AsInt64() accessors.\n\nThe serialization format is:\n\n``` <quantity>        ::= <signedNumber><suffix>\n\n\t(Note that <suffix> may be empty, from the \"\" case in <decimalSI>.)\n\n<digit>           ::= 0 | 1 | ... | 9 <digits>          ::= <digit> | <digit><digits> <number>          ::= <digits> | <digits>.<digits> | <digits>. | .<digits> <sign>            ::= \"+\" | \"-\" <signedNumber>    ::= <number> | <sign><number> <suffix>          ::= <binarySI> | <decimalExponent> | <decimalSI> <binarySI>        ::= Ki | Mi | Gi | Ti | Pi | Ei\n\n\t(International System of units; See: http://physics.nist.gov/cuu/Units/binary.html)\n\n<decimalSI>       ::= m | \"\" | k | M | G | T | P | E\n\n\t(Note that 1024 = 1Ki but 1000 = 1k; I didn't choose the capitalization.)\n\n<decimalExponent> ::= \"e\" <signedNumber> | \"E\" <signedNumber> ```\n\nNo matter which of the three exponent forms is used, no quantity may represent a number greater than 2^63-1 in magnitude, nor may it have more than 3 decimal places. Numbers larger or more precise will be capped or rounded up. (E.g.: 0.1m will rounded up to 1m.) This may be extended in the future if we require larger or smaller quantities.\n\nWhen a Quantity is parsed from a string, it will remember the type of suffix it had, and will use the same type again when it is serialized.\n\nBefore serializing, Quantity will be put in \"canonical form\". This means that Exponent/suffix will be adjusted up or down (with a corresponding increase or decrease in Mantissa) such that:\n\n- No precision is lost - No fractional digits will be emitted - The exponent (or suffix) is as large as possible.\n\nThe sign will be omitted unless the number is negative.\n\nExamples:\n\n- 1.5 will be serialized as \"1500m\" - 1.5Gi will be serialized as \"1536Mi\"\n\nNote that the quantity will NEVER be internally represented by a floating point number. That is the whole point of this exercise.\n\nNon-canonical values will still parse as long as they are well formed, but will be re-emitted in their canonical form. (So always use canonical form, or don't diff.)\n\nThis format is intended to make it difficult to use these numbers without writing some sort of special handling code in the hopes that that will cause implementors to also use a fixed point implementation."
                          maxLength: 64
                          x-kubernetes-int-or-string: true
                        description: 'Limits describes the maximum amount of compute resources allowed. More info: https://kubernetes.io/docs/concepts/configuration/manage-resources-containers/'
                        maxProperties: 16
                        type: object
                      requests:
                        additionalProperties:
                          description: "Quantity is a fixed-point representation of a number. It provides convenient marshaling/unmarshaling in JSON and YAML, in addition to String() and AsInt64() accessors.\n\nThe serialization format is:\n\n``` <quantity>        ::= <signedNumber><suffix>\n\n\t(Note that <suffix> may be empty, from the \"\" case in <decimalSI>.)\n\n<digit>           ::= 0 | 1 | ... | 9 <digits>          ::= <digit> | <digit><digits> <number>          ::= <digits> | <digits>.<digits> | <digits>. | .<digits> <sign>            ::= \"+\" | \"-\" <signedNumber>    ::= <number> | <sign><number> <suffix>          ::= <binarySI> | <decimalExponent> | <decimalSI> <binarySI>        ::= Ki | Mi | Gi | Ti | Pi | Ei\n\n\t(International System of units; See: http://physics.nist.gov/cuu/Units/binary.html)\n\n<decimalSI>       ::= m | \"\" | k | M | G | T | P | E\n\n\t(Note that 1024 = 1Ki but 1000 = 1k; I didn't choose the capitalization.)\n\n<decimalExponent> ::= \"e\" <signedNumber> | \"E\" <signedNumber> ```\n\nNo matter which of the three exponent forms is used, no quantity may represent a number greater than 2^63-1 in magnitude, nor may it have more than 3 decimal places. Numbers larger or more precise will be capped or rounded up. (E.g.: 0.1m will rounded up to 1m.) This may be extended in the future if we require larger or smaller quantities.\n\nWhen a Quantity is parsed from a string, it will remember the type of suffix it had, and will use the same type again when it is serialized.\n\nBefore serializing, Quantity will be put in \"canonical form\". This means that Exponent/suffix will be adjusted up or down (with a corresponding increase or decrease in Mantissa) such that:\n\n- No precision is lost - No fractional digits will be emitted - The exponent (or suffix) is as large as possible.\n\nThe sign will be omitted unless the number is negative.\n\nExamples:\n\n- 1.5 will be serialized as \"1500m\" - 1.5Gi will be serialized as \"1536Mi\"\n\nNote that the quantity will NEVER be internally represented by a floating point number. That is the whole point of this exercise.\n\nNon-canonical values will still parse as long as they are well formed, but will be re-emitted in their canonical form. (So always use canonical form, or don't diff.)\n\nThis format is intended to make it difficult to use these numbers without writing some sort of special handling code in the hopes that that will cause implementors to also use a fixed point implementation."
                          maxLength: 64
                          x-kubernetes-int-or-string: true
                        description: 'Requests describes the minimum amount of compute resources required. If Requests is omitted for a container, it defaults to Limits if that is explicitly specified, otherwise to an implementation-defined value. Requests cannot exceed Limits. More info: https://kubernetes.io/docs/concepts/configuration/manage-resources-containers/'
                        maxProperties: 16
                        type: object
                    type: object
                  staleStateAfter:
                    default: 100ms
                    description: 'A UAV state older than this is stale: the controller then commands a hover.'
                    maxLength: 32
                    pattern: ^([0-9]+(\.[0-9]+)?(ns|us|ms|s|m|h))+$
                    type: string
                  tolerations:
                    description: Tolerations of the MPC and master pods (edge nodes are often tainted).
                    items:
                      description: The pod this Toleration is attached to tolerates any taint that matches the triple <key,value,effect> using the matching operator <operator>.
                      properties:
                        effect:
                          description: Effect indicates the taint effect to match. Empty means match all taint effects. When specified, allowed values are NoSchedule, PreferNoSchedule and NoExecute.
                          type: string
                        key:
                          description: Key is the taint key that the toleration applies to. Empty means match all taint keys. If the key is empty, operator must be Exists; this combination means to match all values and all keys.
                          type: string
                        operator:
                          description: Operator represents a key's relationship to the value. Valid operators are Exists and Equal. Defaults to Equal. Exists is equivalent to wildcard for value, so that a pod can tolerate all taints of a particular category.
                          type: string
                        tolerationSeconds:
                          description: TolerationSeconds represents the period of time the toleration (which must be of effect NoExecute, otherwise this field is ignored) tolerates the taint. By default, it is not set, which means tolerate the taint forever (do not evict). Zero and negative values will be treated as 0 (evict immediately) by the system.
                          format: int64
                          type: integer
                        value:
                          description: Value is the taint value the toleration matches to. If the operator is Exists, the value should be empty, otherwise just a regular string.
                          type: string
                      type: object
                    nullable: true
                    type: array
                type: object
                x-kubernetes-validations:
                - message: controller.staleStateAfter must be a positive duration such as 100ms
                  rule: duration(self.staleStateAfter) > duration('0s')
                - message: 'controller.resources: every limit and request must be a quantity such as 500m, 2 or 256Mi'
                  rule: '!has(self.resources) || ((!has(self.resources.limits) || self.resources.limits.all(k, isQuantity(string(self.resources.limits[k])))) && (!has(self.resources.requests) || self.resources.requests.all(k, isQuantity(string(self.resources.requests[k])))))'
              mpc:
                default:
                  constraints:
                    angleChangePerStep: 0.1
                    pitch:
                      max: 0.4
                    roll:
                      max: 0.4
                    thrust:
                      max: 15.5
                      min: 3.0
                  delayCompensation: true
                  horizon: 100
                  model:
                    drag:
                    - 0.1
                    - 0.1
                    - 0.2
                    gain:
                    - 1.0
                    - 1.0
                    gravity: 9.81
                    tau:
                    - 0.2
                    - 0.2
                  rateHz: 100.0
                  solver:
                    kind: riccati
                    maxIterations: 30
                    tolerance: 0.00001
                  weights:
                    input:
                    - 3.0
                    - 7.0
                    - 7.0
                    inputRate:
                    - 3.0
                    - 7.0
                    - 7.0
                    state:
                    - 4.0
                    - 4.0
                    - 40.0
                    - 4.0
                    - 4.0
                    - 3.0
                    - 5.0
                    - 5.0
                    terminalScale: 1.0
                description: |-
                  The model predictive controller: horizon, rate, weights, constraints, model and solver.
                  Defaults to the paper's NMPC (N = 100 at 100 Hz).
                properties:
                  constraints:
                    default:
                      angleChangePerStep: 0.1
                      pitch:
                        max: 0.4
                      roll:
                        max: 0.4
                      thrust:
                        max: 15.5
                        min: 3.0
                    description: Box constraints on the inputs and on their change per step.
                    properties:
                      angleChangePerStep:
                        default: 0.1
                        description: Largest change of the roll and pitch references from one step to the next, in radians.
                        format: double
                        maximum: 3.2
                        minimum: 0.0001
                        type: number
                        x-kubernetes-validations:
                        - message: must be at least 0.0001
                          rule: self >= 0.0001
                      pitch:
                        default:
                          max: 0.4
                        description: Pitch reference limit.
                        properties:
                          max:
                            default: 0.4
                            description: Largest magnitude of the angle reference, in radians.
                            format: double
                            maximum: 1.5
                            minimum: 0.0001
                            type: number
                            x-kubernetes-validations:
                            - message: must be at least 0.0001
                              rule: self >= 0.0001
                        type: object
                      roll:
                        default:
                          max: 0.4
                        description: Roll reference limit.
                        properties:
                          max:
                            default: 0.4
                            description: Largest magnitude of the angle reference, in radians.
                            format: double
                            maximum: 1.5
                            minimum: 0.0001
                            type: number
                            x-kubernetes-validations:
                            - message: must be at least 0.0001
                              rule: self >= 0.0001
                        type: object
                      thrust:
                        default:
                          max: 15.5
                          min: 3.0
                        description: Mass-normalised thrust bounds in m/s^2.
                        properties:
                          max:
                            default: 15.5
                            description: 'Largest mass-normalised thrust, in m/s^2 (hummingbird: 24 N / 0.716 kg is about 33).'
                            format: double
                            maximum: 100.0
                            minimum: 0.0
                            type: number
                          min:
                            default: 3.0
                            description: Smallest mass-normalised thrust, in m/s^2.
                            format: double
                            maximum: 100.0
                            minimum: 0.0
                            type: number
                        type: object
                        x-kubernetes-validations:
                        - message: thrust.min must be less than thrust.max
                          rule: self.min < self.max
                    type: object
                  delayCompensation:
                    default: true
                    description: |-
                      Predict the state forward over the measured uplink and downlink delays before
                      optimising, so the input is computed for the time it will act.
                    type: boolean
                  horizon:
                    default: 100
                    description: Number of prediction steps N of the optimal control problem.
                    format: uint32
                    maximum: 2000.0
                    minimum: 1.0
                    type: integer
                  model:
                    default:
                      drag:
                      - 0.1
                      - 0.1
                      - 0.2
                      gain:
                      - 1.0
                      - 1.0
                      gravity: 9.81
                      tau:
                      - 0.2
                      - 0.2
                    description: Parameters of the UAV model used for prediction.
                    properties:
                      drag:
                        default:
                        - 0.1
                        - 0.1
                        - 0.2
                        description: Linear drag coefficients Ax, Ay, Az, in 1/s.
                        items:
                          format: double
                          maximum: 10.0
                          minimum: 0.0
                          type: number
                        maxItems: 3
                        minItems: 3
                        type: array
                      gain:
                        default:
                        - 1.0
                        - 1.0
                        description: Gains of the roll and pitch response (dimensionless).
                        items:
                          format: double
                          maximum: 10.0
                          minimum: 0.01
                          type: number
                          x-kubernetes-validations:
                          - message: must be at least 0.01
                            rule: self >= 0.01
                        maxItems: 2
                        minItems: 2
                        type: array
                      gravity:
                        default: 9.81
                        description: Gravitational acceleration in m/s^2.
                        format: double
                        maximum: 30.0
                        minimum: 0.1
                        type: number
                        x-kubernetes-validations:
                        - message: must be at least 0.1
                          rule: self >= 0.1
                      tau:
                        default:
                        - 0.2
                        - 0.2
                        description: Time constants of the roll and pitch response, in seconds.
                        items:
                          format: double
                          maximum: 10.0
                          minimum: 0.001
                          type: number
                          x-kubernetes-validations:
                          - message: must be at least 0.001
                            rule: self >= 0.001
                        maxItems: 2
                        minItems: 2
                        type: array
                    type: object
                  rateHz:
                    default: 100.0
                    description: 'Control rate in hertz: how often a new input is computed and sent.'
                    format: double
                    maximum: 1000.0
                    minimum: 1.0
                    type: number
                  solver:
                    default:
                      kind: riccati
                      maxIterations: 30
                      tolerance: 0.00001
                    description: Which QP solver runs each real-time iteration, and its budget.
                    properties:
                      kind:
                        default: riccati
                        description: 'Which QP solver to use: riccati (fast, default) or clarabel (reference).'
                        enum:
                        - riccati
                        - clarabel
                        type: string
                      maxIterations:
                        default: 30
                        description: Largest number of interior-point iterations of one solve.
                        format: uint32
                        maximum: 1000.0
                        minimum: 1.0
                        type: integer
                      timeBudget:
                        description: |-
                          Wall-clock budget of one solve (for example 5ms); when unset, 80% of the control period.
                          A solve that overruns it is abandoned and the previous plan's next input is sent.
                        maxLength: 32
                        nullable: true
                        pattern: ^([0-9]+(\.[0-9]+)?(ns|us|ms|s|m|h))+$
                        type: string
                      tolerance:
                        default: 0.00001
                        description: Convergence tolerance of the interior-point method (gap and residuals).
                        format: double
                        maximum: 1.0
                        minimum: 1e-12
                        type: number
                        x-kubernetes-validations:
                        - message: must be at least 0.000000000001
                          rule: self >= 0.000000000001
                    type: object
                  stepSeconds:
                    description: Prediction step in seconds; when unset it is one control period, 1 / rateHz.
                    format: double
                    maximum: 1.0
                    minimum: 0.0001
                    nullable: true
                    type: number
                    x-kubernetes-validations:
                    - message: must be at least 0.0001
                      rule: self >= 0.0001
                  weights:
                    default:
                      input:
                      - 3.0
                      - 7.0
                      - 7.0
                      inputRate:
                      - 3.0
                      - 7.0
                      - 7.0
                      state:
                      - 4.0
                      - 4.0
                      - 40.0
                      - 4.0
                      - 4.0
                      - 3.0
                      - 5.0
                      - 5.0
                      terminalScale: 1.0
                    description: Weights of the quadratic cost.
                    properties:
                      input:
                        default:
                        - 3.0
                        - 7.0
                        - 7.0
                        description: Weights on the deviation from the hover input, 3 values for thrust, roll reference, pitch reference.
                        items:
                          format: double
                          type: number
                        maxItems: 3
                        minItems: 3
                        type: array
                      inputRate:
                        default:
                        - 3.0
                        - 7.0
                        - 7.0
                        description: Weights on the change of the input between steps, 3 values for thrust, roll reference, pitch reference.
                        items:
                          format: double
                          type: number
                        maxItems: 3
                        minItems: 3
                        type: array
                      state:
                        default:
                        - 4.0
                        - 4.0
                        - 40.0
                        - 4.0
                        - 4.0
                        - 3.0
                        - 5.0
                        - 5.0
                        description: State tracking weights, 8 values for x, y, z, vx, vy, vz, roll, pitch.
                        items:
                          format: double
                          type: number
                        maxItems: 8
                        minItems: 8
                        type: array
                      terminalScale:
                        default: 1.0
                        description: Multiplier of the state weights at the last step of the horizon (terminal cost).
                        format: double
                        maximum: 1000.0
                        minimum: 0.0
                        type: number
                    type: object
                    x-kubernetes-validations:
                    - message: weights must be non-negative
                      rule: self.state.all(w, w >= 0.0) && self.input.all(w, w >= 0.0) && self.inputRate.all(w, w >= 0.0)
                type: object
                x-kubernetes-validations:
                - message: 'the prediction window (horizon x stepSeconds) must not exceed 60 s: shorten the horizon or the step'
                  rule: '!has(self.stepSeconds) || self.stepSeconds * double(self.horizon) <= 60.0'
                - message: 'constraints.thrust must contain model.gravity, the hover thrust: the UAV could not hover otherwise'
                  rule: self.constraints.thrust.max > self.model.gravity && self.constraints.thrust.min < self.model.gravity
              rollout:
                default:
                  analysis: 30s
                  autoRollback: true
                  progressDeadline: 2m
                  revisionHistoryLimit: 10
                description: How a configuration change is rolled out and rolled back.
                properties:
                  analysis:
                    default: 30s
                    description: How long a new revision must meet its SLOs, commanding, before it becomes stable.
                    maxLength: 32
                    pattern: ^([0-9]+(\.[0-9]+)?(ns|us|ms|s|m|h))+$
                    type: string
                  autoRollback:
                    default: true
                    description: Put the last revision that met its SLOs back when a new one breaches them.
                    type: boolean
                  keepPrevious:
                    description: |-
                      How long the previous revision keeps running in shadow after a handover, ready to
                      take command back at once on a breach. Default: `rollout.analysis`.
                    maxLength: 32
                    nullable: true
                    pattern: ^([0-9]+(\.[0-9]+)?(ns|us|ms|s|m|h))+$
                    type: string
                  preflight:
                    description: |-
                      How long a new revision flies in shadow (live state, no commands) and must meet its
                      SLOs before it takes command. Default: `slo.window`.
                    maxLength: 32
                    nullable: true
                    pattern: ^([0-9]+(\.[0-9]+)?(ns|us|ms|s|m|h))+$
                    type: string
                  progressDeadline:
                    default: 2m
                    description: |-
                      How long a new revision's pod may take to become ready (scheduled, image pulled,
                      registered with the ROS master) before its pre-flight fails.
                    maxLength: 32
                    pattern: ^([0-9]+(\.[0-9]+)?(ns|us|ms|s|m|h))+$
                    type: string
                  revisionHistoryLimit:
                    default: 10
                    description: How many old revisions (ControllerRevisions) to keep.
                    format: uint32
                    maximum: 100.0
                    minimum: 1.0
                    type: integer
                type: object
                x-kubernetes-validations:
                - message: rollout.analysis must be a positive duration such as 30s
                  rule: duration(self.analysis) > duration('0s')
                - message: rollout.preflight must be a positive duration such as 10s
                  rule: '!has(self.preflight) || duration(self.preflight) > duration(''0s'')'
                - message: rollout.progressDeadline must be a positive duration such as 2m
                  rule: duration(self.progressDeadline) > duration('0s')
                - message: rollout.keepPrevious must not be negative
                  rule: '!has(self.keepPrevious) || duration(self.keepPrevious) >= duration(''0s'')'
              rosMaster:
                default:
                  image: localhost/edge-mpc/rosmaster:0.1.0
                  managed: true
                  port: 11311
                  shared: false
                description: 'The ROS master the controller and the UAV register with: a pod the operator manages, or an external one.'
                properties:
                  image:
                    default: localhost/edge-mpc/rosmaster:0.1.0
                    description: Image of the managed master; any image with `rosmaster` on its PATH works.
                    minLength: 1
                    type: string
                  managed:
                    default: true
                    description: Run a ROS master pod (rosmaster --core) for this controller. When false, `uri` names an external master.
                    type: boolean
                  port:
                    default: 11311
                    description: TCP port of the managed master on the node's network (hostNetwork).
                    format: uint16
                    maximum: 65535.0
                    minimum: 1024.0
                    type: integer
                  resources:
                    description: Compute resources of the master container.
                    nullable: true
                    properties:
                      claims:
                        description: |-
                          Claims lists the names of resources, defined in spec.resourceClaims, that are used by this container.

                          This field depends on the DynamicResourceAllocation feature gate.

                          This field is immutable. It can only be set for containers.
                        items:
                          description: ResourceClaim references one entry in PodSpec.ResourceClaims.
                          properties:
                            name:
                              description: Name must match the name of one entry in pod.spec.resourceClaims of the Pod where this field is used. It makes that resource available inside a container.
                              type: string
                            request:
                              description: Request is the name chosen for a request in the referenced claim. If empty, everything from the claim is made available, otherwise only the result of this request.
                              type: string
                          required:
                          - name
                          type: object
                        type: array
                      limits:
                        additionalProperties:
                          description: "Quantity is a fixed-point representation of a number. It provides convenient marshaling/unmarshaling in JSON and YAML, in addition to String() and AsInt64() accessors.\n\nThe serialization format is:\n\n``` <quantity>        ::= <signedNumber><suffix>\n\n\t(Note that <suffix> may be empty, from the \"\" case in <decimalSI>.)\n\n<digit>           ::= 0 | 1 | ... | 9 <digits>          ::= <digit> | <digit><digits> <number>          ::= <digits> | <digits>.<digits> | <digits>. | .<digits> <sign>            ::= \"+\" | \"-\" <signedNumber>    ::= <number> | <sign><number> <suffix>          ::= <binarySI> | <decimalExponent> | <decimalSI> <binarySI>        ::= Ki | Mi | Gi | Ti | Pi | Ei\n\n\t(International System of units; See: http://physics.nist.gov/cuu/Units/binary.html)\n\n<decimalSI>       ::= m | \"\" | k | M | G | T | P | E\n\n\t(Note that 1024 = 1Ki but 1000 = 1k; I didn't choose the capitalization.)\n\n<decimalExponent> ::= \"e\" <signedNumber> | \"E\" <signedNumber> ```\n\nNo matter which of the three exponent forms is used, no quantity may represent a number greater than 2^63-1 in magnitude, nor may it have more than 3 decimal places. Numbers larger or more precise will be capped or rounded up. (E.g.: 0.1m will rounded up to 1m.) This may be extended in the future if we require larger or smaller quantities.\n\nWhen a Quantity is parsed from a string, it will remember the type of suffix it had, and will use the same type again when it is serialized.\n\nBefore serializing, Quantity will be put in \"canonical form\". This means that Exponent/suffix will be adjusted up or down (with a corresponding increase or decrease in Mantissa) such that:\n\n- No precision is lost - No fractional digits will be emitted - The exponent (or suffix) is as large as possible.\n\nThe sign will be omitted unless the number is negative.\n\nExamples:\n\n- 1.5 will be serialized as \"1500m\" - 1.5Gi will be serialized as \"1536Mi\"\n\nNote that the quantity will NEVER be internally represented by a floating point number. That is the whole point of this exercise.\n\nNon-canonical values will still parse as long as they are well formed, but will be re-emitted in their canonical form. (So always use canonical form, or don't diff.)\n\nThis format is intended to make it difficult to use these numbers without writing some sort of special handling code in the hopes that that will cause implementors to also use a fixed point implementation."
                          maxLength: 64
                          x-kubernetes-int-or-string: true
                        description: 'Limits describes the maximum amount of compute resources allowed. More info: https://kubernetes.io/docs/concepts/configuration/manage-resources-containers/'
                        maxProperties: 16
                        type: object
                      requests:
                        additionalProperties:
                          description: "Quantity is a fixed-point representation of a number. It provides convenient marshaling/unmarshaling in JSON and YAML, in addition to String() and AsInt64() accessors.\n\nThe serialization format is:\n\n``` <quantity>        ::= <signedNumber><suffix>\n\n\t(Note that <suffix> may be empty, from the \"\" case in <decimalSI>.)\n\n<digit>           ::= 0 | 1 | ... | 9 <digits>          ::= <digit> | <digit><digits> <number>          ::= <digits> | <digits>.<digits> | <digits>. | .<digits> <sign>            ::= \"+\" | \"-\" <signedNumber>    ::= <number> | <sign><number> <suffix>          ::= <binarySI> | <decimalExponent> | <decimalSI> <binarySI>        ::= Ki | Mi | Gi | Ti | Pi | Ei\n\n\t(International System of units; See: http://physics.nist.gov/cuu/Units/binary.html)\n\n<decimalSI>       ::= m | \"\" | k | M | G | T | P | E\n\n\t(Note that 1024 = 1Ki but 1000 = 1k; I didn't choose the capitalization.)\n\n<decimalExponent> ::= \"e\" <signedNumber> | \"E\" <signedNumber> ```\n\nNo matter which of the three exponent forms is used, no quantity may represent a number greater than 2^63-1 in magnitude, nor may it have more than 3 decimal places. Numbers larger or more precise will be capped or rounded up. (E.g.: 0.1m will rounded up to 1m.) This may be extended in the future if we require larger or smaller quantities.\n\nWhen a Quantity is parsed from a string, it will remember the type of suffix it had, and will use the same type again when it is serialized.\n\nBefore serializing, Quantity will be put in \"canonical form\". This means that Exponent/suffix will be adjusted up or down (with a corresponding increase or decrease in Mantissa) such that:\n\n- No precision is lost - No fractional digits will be emitted - The exponent (or suffix) is as large as possible.\n\nThe sign will be omitted unless the number is negative.\n\nExamples:\n\n- 1.5 will be serialized as \"1500m\" - 1.5Gi will be serialized as \"1536Mi\"\n\nNote that the quantity will NEVER be internally represented by a floating point number. That is the whole point of this exercise.\n\nNon-canonical values will still parse as long as they are well formed, but will be re-emitted in their canonical form. (So always use canonical form, or don't diff.)\n\nThis format is intended to make it difficult to use these numbers without writing some sort of special handling code in the hopes that that will cause implementors to also use a fixed point implementation."
                          maxLength: 64
                          x-kubernetes-int-or-string: true
                        description: 'Requests describes the minimum amount of compute resources required. If Requests is omitted for a container, it defaults to Limits if that is explicitly specified, otherwise to an implementation-defined value. Requests cannot exceed Limits. More info: https://kubernetes.io/docs/concepts/configuration/manage-resources-containers/'
                        maxProperties: 16
                        type: object
                    type: object
                  shared:
                    default: false
                    description: |-
                      Share one managed master with the other MpcControllers of the namespace that share
                      the same port: one pod (`shared-rosmaster-PORT`) owned by all of them, which lives
                      while any of them does. Saves a master pod (about 16 MiB) per controller in a fleet;
                      the sharers must agree on image, resources and placement.
                    type: boolean
                  uri:
                    description: URI of an external ROS master, for example http://10.0.0.5:11311.
                    nullable: true
                    pattern: ^https?://[^\s/:]+(:[0-9]{1,5})?/?$
                    type: string
                type: object
                x-kubernetes-validations:
                - message: 'rosMaster.resources: every limit and request must be a quantity such as 500m, 2 or 256Mi'
                  rule: '!has(self.resources) || ((!has(self.resources.limits) || self.resources.limits.all(k, isQuantity(string(self.resources.limits[k])))) && (!has(self.resources.requests) || self.resources.requests.all(k, isQuantity(string(self.resources.requests[k])))))'
                - message: rosMaster.uri is required when rosMaster.managed is false
                  rule: self.managed || has(self.uri)
                - message: 'rosMaster.uri names an external master: set rosMaster.managed to false to use it'
                  rule: '!(self.managed && has(self.uri))'
                - message: 'rosMaster.shared shares a master the operator manages: set rosMaster.managed to true (an external master named by rosMaster.uri can be shared as it is)'
                  rule: '!self.shared || self.managed'
              slo:
                default:
                  consecutiveBreaches: 3
                  deadlineMissRatio: 0.01
                  downlinkP99: 30ms
                  executionP99: 5ms
                  fallbackRatio: 0.05
                  interval: 2s
                  minSamples: 200
                  noData: Inconclusive
                  solverFailureRatio: 0.05
                  trackingErrorP99: 0.5
                  uplinkP99: 30ms
                  window: 10s
                description: Latency objectives of the controller, measured by the controller itself.
                properties:
                  consecutiveBreaches:
                    default: 3
                    description: Failed evaluations in a row that make a breach.
                    format: uint32
                    maximum: 100.0
                    minimum: 1.0
                    type: integer
                  deadlineMissRatio:
                    description: Largest allowed share of control steps that miss their period, from 0 to 1.
                    format: double
                    maximum: 1.0
                    minimum: 0.0
                    nullable: true
                    type: number
                  downlinkP99:
                    description: 'Largest allowed p99 of the downlink delay (d3: command stamp to arrival at the UAV).'
                    maxLength: 32
                    nullable: true
                    pattern: ^([0-9]+(\.[0-9]+)?(ns|us|ms|s|m|h))+$
                    type: string
                  executionP99:
                    description: 'Largest allowed p99 of the execution time of one control step (d2: step start to publish).'
                    maxLength: 32
                    nullable: true
                    pattern: ^([0-9]+(\.[0-9]+)?(ns|us|ms|s|m|h))+$
                    type: string
                  fallbackRatio:
                    default: 0.05
                    description: |-
                      Largest allowed share of control steps that sent the previous plan's input or a
                      hover instead of a fresh solution, from 0 to 1. Default 0.05, also when other
                      objectives are set; 1 turns it off.
                    format: double
                    maximum: 1.0
                    minimum: 0.0
                    nullable: true
                    type: number
                  interval:
                    default: 2s
                    description: Time between two evaluations.
                    maxLength: 32
                    pattern: ^([0-9]+(\.[0-9]+)?(ns|us|ms|s|m|h))+$
                    type: string
                  minSamples:
                    default: 200
                    description: Fewest samples in a window for an evaluation to count; fewer is Inconclusive.
                    format: uint32
                    maximum: 1000000.0
                    minimum: 1.0
                    type: integer
                  noData:
                    default: Inconclusive
                    description: What a missing measurement (too few samples, endpoint unreachable) means.
                    enum:
                    - Inconclusive
                    - Breach
                    - Pass
                    type: string
                  solverFailureRatio:
                    default: 0.05
                    description: |-
                      Largest allowed share of control steps whose solve did not end solved (failed, or
                      hit its iteration or time limit), from 0 to 1. Default 0.05, also when other
                      objectives are set; 1 turns it off.
                    format: double
                    maximum: 1.0
                    minimum: 0.0
                    nullable: true
                    type: number
                  trackingErrorP99:
                    default: 0.5
                    description: |-
                      Largest allowed p99 of the tracking error, metres: the Euclidean distance between
                      the UAV's position and the reference at the state's time. Judged while the revision
                      commands (a shadow measures the UAV that another controller flies). Default 0.5,
                      also when other objectives are set (the control quality objectives are on unless
                      turned off: a large value turns this one off).
                    format: double
                    nullable: true
                    type: number
                  uplinkP99:
                    description: 'Largest allowed p99 of the uplink delay (d1: odometry stamp to arrival at the controller).'
                    maxLength: 32
                    nullable: true
                    pattern: ^([0-9]+(\.[0-9]+)?(ns|us|ms|s|m|h))+$
                    type: string
                  window:
                    default: 10s
                    description: Window over which the quantiles of one evaluation are computed.
                    maxLength: 32
                    pattern: ^([0-9]+(\.[0-9]+)?(ns|us|ms|s|m|h))+$
                    type: string
                type: object
                x-kubernetes-validations:
                - message: slo.window must be a positive duration such as 10s
                  rule: duration(self.window) > duration('0s')
                - message: slo.interval must be a positive duration such as 2s
                  rule: duration(self.interval) > duration('0s')
                - message: slo.interval must not be longer than slo.window
                  rule: duration(self.interval) <= duration(self.window)
                - message: slo.executionP99 must be positive
                  rule: '!has(self.executionP99) || duration(self.executionP99) > duration(''0s'')'
                - message: slo.uplinkP99 must be positive
                  rule: '!has(self.uplinkP99) || duration(self.uplinkP99) > duration(''0s'')'
                - message: slo.downlinkP99 must be positive
                  rule: '!has(self.downlinkP99) || duration(self.downlinkP99) > duration(''0s'')'
                - message: slo.trackingErrorP99 must be a positive distance in metres
                  rule: '!has(self.trackingErrorP99) || self.trackingErrorP99 > 0.0'
              standby:
                description: |-
                  A hot standby: a second pod of the commanding revision in shadow that takes
                  command by itself when the command topic falls silent. Off by default.
                properties:
                  antiAffinity:
                    default: Preferred
                    description: |-
                      Whether the standby must run on another node than the commander (Required) or
                      should (Preferred, the default: on one node it runs beside it).
                    enum:
                    - Preferred
                    - Required
                    type: string
                  enabled:
                    default: false
                    description: Keep a standby running beside the commanding controller.
                    type: boolean
                  failoverAfter:
                    description: |-
                      Silence on the command topic after which the standby takes command. Default: 3
                      control periods (30ms at 100 Hz); at least 2.
                    maxLength: 32
                    nullable: true
                    pattern: ^([0-9]+(\.[0-9]+)?(ns|us|ms|s|m|h))+$
                    type: string
                type: object
                x-kubernetes-validations:
                - message: standby.failoverAfter must be a positive duration such as 30ms
                  rule: '!has(self.failoverAfter) || duration(self.failoverAfter) > duration(''0s'')'
              uav:
                default:
                  commandTopic: command/roll_pitch_yawrate_thrust
                  latencyFeedbackTopic: command/latency_feedback
                  massKg: 0.716
                  name: hummingbird
                  odometryTopic: odometry_sensor1/odometry
                  referenceTopic: command/trajectory
                  rosNamespace: /hummingbird
                  setpointTopic: command/pose
                description: 'The target UAV: its name, ROS namespace, topics and mass. Defaults to the RotorS hummingbird.'
                properties:
                  commandTopic:
                    default: command/roll_pitch_yawrate_thrust
                    description: Topic the controller publishes its command on, `mav_msgs/RollPitchYawrateThrust` (thrust.z in newtons).
                    minLength: 1
                    pattern: ^\S+$
                    type: string
                  latencyFeedbackTopic:
                    default: command/latency_feedback
                    description: |-
                      Topic on which the UAV side reports when each command arrived (the downlink delay, d3).
                      Optional: a UAV that does not publish it leaves d3 unmeasured.
                    minLength: 1
                    pattern: ^\S+$
                    type: string
                  massKg:
                    default: 0.716
                    description: Mass of the UAV in kilograms, used to turn mass-normalised thrust into newtons.
                    format: double
                    maximum: 100.0
                    minimum: 0.01
                    type: number
                    x-kubernetes-validations:
                    - message: must be at least 0.01
                      rule: self >= 0.01
                  name:
                    default: hummingbird
                    description: Name of the UAV, used in logs, metrics labels and events.
                    maxLength: 63
                    minLength: 1
                    type: string
                  odometryTopic:
                    default: odometry_sensor1/odometry
                    description: Topic of the UAV's state, `nav_msgs/Odometry` with the twist in the body frame (as RotorS publishes it).
                    minLength: 1
                    pattern: ^\S+$
                    type: string
                  referenceTopic:
                    default: command/trajectory
                    description: Topic of the reference trajectory, `trajectory_msgs/MultiDOFJointTrajectory`.
                    minLength: 1
                    pattern: ^\S+$
                    type: string
                  rosNamespace:
                    default: /hummingbird
                    description: ROS namespace of the UAV; relative topic names below are resolved in it.
                    pattern: ^/([A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*)?$
                    type: string
                  setpointTopic:
                    default: command/pose
                    description: Topic of a single position setpoint, `geometry_msgs/PoseStamped`.
                    minLength: 1
                    pattern: ^\S+$
                    type: string
                type: object
            type: object
            x-kubernetes-validations:
            - message: 'standby.failoverAfter must be at least two control periods (20ms at mpc.rateHz 100): a shorter silence is a late command, not a dead commander'
              rule: '!has(self.standby) || !has(self.standby.failoverAfter) || double(duration(self.standby.failoverAfter).getMilliseconds()) * (has(self.mpc) && has(self.mpc.rateHz) ? self.mpc.rateHz : 100.0) >= 2000.0'
            - message: 'controller.metricsPort must be at most 65530: the MPC pods take metricsPort to metricsPort + 5 (one port per slot) on the node''s network'
              rule: '!has(self.controller) || !has(self.controller.metricsPort) || self.controller.metricsPort <= 65530'
            - message: 'rosMaster.port must lie outside controller.metricsPort to metricsPort + 5: the MPC pods take those six ports (one per slot) on the node''s network, beside the ROS master''s'
              rule: '!has(self.rosMaster) || !has(self.controller) || !self.rosMaster.managed || self.rosMaster.port < self.controller.metricsPort || self.rosMaster.port > self.controller.metricsPort + 5'
          status:
            description: What the operator observed and did.
            nullable: true
            properties:
              analysis:
                description: 'The SLO analysis of the running revision: under analysis until it becomes stable, then watched.'
                nullable: true
                properties:
                  breachedSince:
                    description: Set while the revision is in breach (consecutiveBreaches failures in a row, not yet recovered).
                    format: date-time
                    nullable: true
                    type: string
                  consecutiveFailures:
                    default: 0
                    description: Failed evaluations in a row (inconclusive ones neither count nor break the run).
                    format: uint32
                    minimum: 0.0
                    type: integer
                  consecutivePasses:
                    default: 0
                    description: Passed evaluations in a row.
                    format: uint32
                    minimum: 0.0
                    type: integer
                  failed:
                    default: 0
                    format: uint64
                    minimum: 0.0
                    type: integer
                  failingSince:
                    description: Time of the first failed evaluation of the current run of failures.
                    format: date-time
                    nullable: true
                    type: string
                  inconclusive:
                    default: 0
                    format: uint64
                    minimum: 0.0
                    type: integer
                  lastEvaluation:
                    description: The most recent evaluation, with every measurement.
                    nullable: true
                    properties:
                      countedAs:
                        description: 'What it counted as after `slo.noData`: Pass, Fail or Inconclusive.'
                        type: string
                      measurements:
                        description: 'Each evaluated SLO: measured against threshold.'
                        items:
                          description: One SLO measured against its threshold.
                          properties:
                            measured:
                              description: The measured value (a Go duration or a ratio), unset without enough samples.
                              nullable: true
                              type: string
                            samples:
                              description: 'Samples (for the ratio: control steps) in the window.'
                              format: uint64
                              minimum: 0.0
                              type: integer
                            slo:
                              description: |-
                                executionP99, uplinkP99, downlinkP99, deadlineMissRatio, trackingErrorP99,
                                fallbackRatio or solverFailureRatio.
                              type: string
                            threshold:
                              description: The objective (a Go duration or a ratio).
                              type: string
                            verdict:
                              description: Pass, Fail, Inconclusive, or NotMeasured (an objective a shadow cannot measure).
                              type: string
                          required:
                          - samples
                          - slo
                          - threshold
                          - verdict
                          type: object
                        type: array
                      message:
                        description: One line with the numbers.
                        type: string
                      time:
                        description: When it was made.
                        format: date-time
                        type: string
                      verdict:
                        description: Pass, Fail or Inconclusive, as measured.
                        type: string
                    required:
                    - countedAs
                    - message
                    - time
                    - verdict
                    type: object
                  passed:
                    default: 0
                    description: Evaluations of this revision by verdict.
                    format: uint64
                    minimum: 0.0
                    type: integer
                  phase:
                    description: Analyzing (a new revision, not yet stable) or Watching (the stable revision).
                    type: string
                  recentEvaluations:
                    description: 'The latest evaluations before it, newest first (at most 10): time, verdict and numbers.'
                    items:
                      description: One earlier evaluation, in short.
                      properties:
                        countedAs:
                          description: 'What it counted as after `slo.noData`: Pass, Fail or Inconclusive.'
                          type: string
                        message:
                          description: One line with the numbers.
                          type: string
                        time:
                          description: Time is a wrapper around time.Time which supports correct marshaling to YAML and JSON.  Wrappers are provided for many of the factory methods that the time package offers.
                          format: date-time
                          type: string
                      required:
                      - countedAs
                      - message
                      - time
                      type: object
                    type: array
                  revision:
                    description: The revision being evaluated.
                    type: string
                  startedAt:
                    description: 'When the analysis period started: the revision''s pod became ready (or it recovered from a breach).'
                    format: date-time
                    nullable: true
                    type: string
                required:
                - phase
                - revision
                type: object
              commanding:
                description: 'The controller that commands: its pod, revision, term and since when.'
                nullable: true
                properties:
                  pod:
                    type: string
                  revision:
                    type: string
                  since:
                    description: When it took command.
                    format: date-time
                    nullable: true
                    type: string
                  term:
                    default: 0
                    description: The term it took command at.
                    format: uint64
                    minimum: 0.0
                    type: integer
                  until:
                    description: 'For the previous commander: when it is let go.'
                    format: date-time
                    nullable: true
                    type: string
                required:
                - pod
                - revision
                type: object
              conditions:
                description: Ready, Progressing and Degraded (metav1.Condition).
                items:
                  description: Condition contains details for one aspect of the current state of this API Resource.
                  properties:
                    lastTransitionTime:
                      description: lastTransitionTime is the last time the condition transitioned from one status to another. This should be when the underlying condition changed.  If that is not known, then using the time when the API field changed is acceptable.
                      format: date-time
                      type: string
                    message:
                      description: message is a human readable message indicating details about the transition. This may be an empty string.
                      type: string
                    observedGeneration:
                      description: observedGeneration represents the .metadata.generation that the condition was set based upon. For instance, if .metadata.generation is currently 12, but the .status.conditions[x].observedGeneration is 9, the condition is out of date with respect to the current state of the instance.
                      format: int64
                      type: integer
                    reason:
                      description: reason contains a programmatic identifier indicating the reason for the condition's last transition. Producers of specific condition types may define expected values and meanings for this field, and whether the values are considered a guaranteed API. The value should be a CamelCase string. This field may not be empty.
                      type: string
                    status:
                      description: status of the condition, one of True, False, Unknown.
                      type: string
                    type:
                      description: type of condition in CamelCase or in foo.example.com/CamelCase.
                      type: string
                  required:
                  - lastTransitionTime
                  - message
                  - reason
                  - status
                  - type
                  type: object
                type: array
                x-kubernetes-list-map-keys:
                - type
                x-kubernetes-list-type: map
              controller:
                description: The MPC pod that commands the UAV.
                nullable: true
                properties:
                  hostIp:
                    description: IP of the node it runs on (its own IP, with host networking).
                    nullable: true
                    type: string
                  name:
                    description: Name of the pod.
                    type: string
                  nodeName:
                    description: Node it runs on.
                    nullable: true
                    type: string
                  phase:
                    description: 'Pod phase: Pending, Running, Succeeded, Failed or Unknown.'
                    nullable: true
                    type: string
                  ready:
                    description: Whether all its containers are ready.
                    type: boolean
                  restarts:
                    description: Container restarts.
                    format: int32
                    type: integer
                  waitingReason:
                    description: Why it is not ready, when the kubelet says (for example ImagePullBackOff, CrashLoopBackOff).
                    nullable: true
                    type: string
                required:
                - name
                - ready
                - restarts
                type: object
              currentRevision:
                description: The revision (configuration hash) of the controller that commands the UAV.
                nullable: true
                type: string
              failedRevision:
                description: |-
                  The revision the spec asks for that breached its SLOs and was rolled back; it is not
                  run again until the spec changes or the `edgempc.io/retry` annotation asks for it.
                nullable: true
                type: string
              failovers:
                description: Failovers seen.
                format: uint64
                minimum: 0.0
                type: integer
              handover:
                description: A handover asked for and not yet seen complete.
                nullable: true
                properties:
                  attempts:
                    default: 0
                    description: Calls made for it, and the last refusal.
                    format: uint32
                    minimum: 0.0
                    type: integer
                  completedAt:
                    description: When it completed.
                    format: date-time
                    nullable: true
                    type: string
                  from:
                    description: The outgoing revision and pod (none when no controller commanded).
                    nullable: true
                    type: string
                  fromPod:
                    nullable: true
                    type: string
                  gapMs:
                    description: |-
                      Time between the outgoing controller's last command and the incoming one's first,
                      as the incoming controller measured it, milliseconds.
                    format: double
                    nullable: true
                    type: number
                  how:
                    description: |-
                      yielded (the outgoing controller handed over) or silence (no outgoing controller, or
                      it could not be reached and the command topic was silent).
                    nullable: true
                    type: string
                  lastError:
                    nullable: true
                    type: string
                  reason:
                    description: |-
                      Rollout (a pre-flown revision takes command), Rollback (command back to the
                      previous or stable revision after a breach) or Restore (no controller commanded).
                    type: string
                  requestedAt:
                    description: When the operator asked for it.
                    format: date-time
                    type: string
                  term:
                    format: uint64
                    minimum: 0.0
                    type: integer
                  to:
                    type: string
                  toPod:
                    type: string
                required:
                - reason
                - requestedAt
                - term
                - to
                - toPod
                type: object
              handovers:
                description: Handovers completed.
                format: uint64
                minimum: 0.0
                type: integer
              lastFailover:
                description: 'The last failover: the standby took command by itself.'
                nullable: true
                properties:
                  at:
                    description: When it took command (the controller's clock).
                    format: date-time
                    type: string
                  firstSeq:
                    default: 0
                    format: uint32
                    minimum: 0.0
                    type: integer
                  fromPod:
                    description: The pod that commanded before (as the operator last saw it).
                    nullable: true
                    type: string
                  gapMs:
                    description: |-
                      Its first command's stamp minus the last command's stamp it saw, milliseconds: the
                      gap at the UAV, give or take the links' jitter.
                    format: double
                    nullable: true
                    type: number
                  lastSeenSeq:
                    default: 0
                    description: Seq of the last command it saw, and of its first.
                    format: uint32
                    minimum: 0.0
                    type: integer
                  observedAt:
                    description: When the operator saw it.
                    format: date-time
                    type: string
                  revision:
                    type: string
                  silenceMs:
                    default: 0.0
                    description: The silence it saw before it commanded, milliseconds.
                    format: double
                    type: number
                  term:
                    description: The term the standby took command with.
                    format: uint64
                    minimum: 0.0
                    type: integer
                  toPod:
                    type: string
                required:
                - at
                - observedAt
                - revision
                - term
                - toPod
                type: object
              lastHandover:
                description: The last completed handover.
                nullable: true
                properties:
                  attempts:
                    default: 0
                    description: Calls made for it, and the last refusal.
                    format: uint32
                    minimum: 0.0
                    type: integer
                  completedAt:
                    description: When it completed.
                    format: date-time
                    nullable: true
                    type: string
                  from:
                    description: The outgoing revision and pod (none when no controller commanded).
                    nullable: true
                    type: string
                  fromPod:
                    nullable: true
                    type: string
                  gapMs:
                    description: |-
                      Time between the outgoing controller's last command and the incoming one's first,
                      as the incoming controller measured it, milliseconds.
                    format: double
                    nullable: true
                    type: number
                  how:
                    description: |-
                      yielded (the outgoing controller handed over) or silence (no outgoing controller, or
                      it could not be reached and the command topic was silent).
                    nullable: true
                    type: string
                  lastError:
                    nullable: true
                    type: string
                  reason:
                    description: |-
                      Rollout (a pre-flown revision takes command), Rollback (command back to the
                      previous or stable revision after a breach) or Restore (no controller commanded).
                    type: string
                  requestedAt:
                    description: When the operator asked for it.
                    format: date-time
                    type: string
                  term:
                    format: uint64
                    minimum: 0.0
                    type: integer
                  to:
                    type: string
                  toPod:
                    type: string
                required:
                - reason
                - requestedAt
                - term
                - to
                - toPod
                type: object
              lastRollback:
                description: 'The last automatic rollback: when, from and to which revision, why, and what was measured.'
                nullable: true
                properties:
                  breachStartedAt:
                    description: The first failed evaluation of the breach.
                    format: date-time
                    nullable: true
                    type: string
                  from:
                    description: The revision that breached its SLOs.
                    type: string
                  measurements:
                    description: The measurements of the evaluation that completed the breach.
                    items:
                      description: One SLO measured against its threshold.
                      properties:
                        measured:
                          description: The measured value (a Go duration or a ratio), unset without enough samples.
                          nullable: true
                          type: string
                        samples:
                          description: 'Samples (for the ratio: control steps) in the window.'
                          format: uint64
                          minimum: 0.0
                          type: integer
                        slo:
                          description: |-
                            executionP99, uplinkP99, downlinkP99, deadlineMissRatio, trackingErrorP99,
                            fallbackRatio or solverFailureRatio.
                          type: string
                        threshold:
                          description: The objective (a Go duration or a ratio).
                          type: string
                        verdict:
                          description: Pass, Fail, Inconclusive, or NotMeasured (an objective a shadow cannot measure).
                          type: string
                      required:
                      - samples
                      - slo
                      - threshold
                      - verdict
                      type: object
                    type: array
                  message:
                    description: One line with the numbers.
                    type: string
                  reason:
                    description: 'Why: LatencySLOBreached.'
                    type: string
                  stableReadyAt:
                    description: When the stable revision's pod was ready again.
                    format: date-time
                    nullable: true
                    type: string
                  time:
                    description: When the operator decided it.
                    format: date-time
                    type: string
                  to:
                    description: The stable revision put back.
                    type: string
                required:
                - from
                - message
                - reason
                - time
                - to
                type: object
              latency:
                description: Live latency summary of the controller.
                nullable: true
                properties:
                  deadlineMissRatio:
                    description: Share of control steps that missed their period.
                    format: double
                    nullable: true
                    type: number
                  downlink:
                    description: 'd3: command stamp to arrival at the UAV.'
                    properties:
                      max:
                        nullable: true
                        type: string
                      p50:
                        nullable: true
                        type: string
                      p99:
                        nullable: true
                        type: string
                      samples:
                        format: uint64
                        minimum: 0.0
                        type: integer
                    required:
                    - samples
                    type: object
                  execution:
                    description: 'd2: control step start to command published.'
                    properties:
                      max:
                        nullable: true
                        type: string
                      p50:
                        nullable: true
                        type: string
                      p99:
                        nullable: true
                        type: string
                      samples:
                        format: uint64
                        minimum: 0.0
                        type: integer
                    required:
                    - samples
                    type: object
                  uplink:
                    description: 'd1: odometry stamp to arrival at the controller.'
                    properties:
                      max:
                        nullable: true
                        type: string
                      p50:
                        nullable: true
                        type: string
                      p99:
                        nullable: true
                        type: string
                      samples:
                        format: uint64
                        minimum: 0.0
                        type: integer
                    required:
                    - samples
                    type: object
                  window:
                    description: Window of these numbers.
                    nullable: true
                    type: string
                required:
                - downlink
                - execution
                - uplink
                type: object
              observedAbort:
                description: The value of the `edgempc.io/abort` annotation the operator last acted on.
                nullable: true
                type: string
              observedGeneration:
                description: The generation of the spec this status describes.
                format: int64
                nullable: true
                type: integer
              observedPromote:
                description: The value of the `edgempc.io/promote` annotation the operator last acted on.
                nullable: true
                type: string
              observedRetry:
                description: The value of the `edgempc.io/retry` annotation the operator last acted on.
                nullable: true
                type: string
              phase:
                description: |-
                  One word for `kubectl get`: Pending, Progressing, Preflight, HandingOver, Analyzing,
                  Running, Degraded or RolledBack.
                nullable: true
                type: string
              preflight:
                description: The pre-flight of a revision in shadow before it may take command.
                nullable: true
                properties:
                  consecutiveFailures:
                    default: 0
                    format: uint32
                    minimum: 0.0
                    type: integer
                  failed:
                    default: 0
                    format: uint64
                    minimum: 0.0
                    type: integer
                  inconclusive:
                    default: 0
                    format: uint64
                    minimum: 0.0
                    type: integer
                  lastEvaluation:
                    description: The most recent evaluation, with every measurement.
                    nullable: true
                    properties:
                      countedAs:
                        description: 'What it counted as after `slo.noData`: Pass, Fail or Inconclusive.'
                        type: string
                      measurements:
                        description: 'Each evaluated SLO: measured against threshold.'
                        items:
                          description: One SLO measured against its threshold.
                          properties:
                            measured:
                              description: The measured value (a Go duration or a ratio), unset without enough samples.
                              nullable: true
                              type: string
                            samples:
                              description: 'Samples (for the ratio: control steps) in the window.'
                              format: uint64
                              minimum: 0.0
                              type: integer
                            slo:
                              description: |-
                                executionP99, uplinkP99, downlinkP99, deadlineMissRatio, trackingErrorP99,
                                fallbackRatio or solverFailureRatio.
                              type: string
                            threshold:
                              description: The objective (a Go duration or a ratio).
                              type: string
                            verdict:
                              description: Pass, Fail, Inconclusive, or NotMeasured (an objective a shadow cannot measure).
                              type: string
                          required:
                          - samples
                          - slo
                          - threshold
                          - verdict
                          type: object
                        type: array
                      message:
                        description: One line with the numbers.
                        type: string
                      time:
                        description: When it was made.
                        format: date-time
                        type: string
                      verdict:
                        description: Pass, Fail or Inconclusive, as measured.
                        type: string
                    required:
                    - countedAs
                    - message
                    - time
                    - verdict
                    type: object
                  message:
                    description: Why it failed, with the numbers, once it has.
                    nullable: true
                    type: string
                  passed:
                    default: 0
                    format: uint64
                    minimum: 0.0
                    type: integer
                  phase:
                    description: Starting (pod not ready yet), Analyzing, Passed or Failed.
                    type: string
                  promoted:
                    description: |-
                      Promoted by hand (the `edgempc.io/promote` annotation): it passes as soon as its
                      pod is ready and standing by, whatever the rest of the period would have shown.
                    type: boolean
                  readyAt:
                    description: 'When its pod became ready: the pre-flight period counts from here.'
                    format: date-time
                    nullable: true
                    type: string
                  reason:
                    description: |-
                      Why it flies: Rollout (a new revision), Rollback (the stable revision, known good,
                      after a breach) or Restore.
                    type: string
                  revision:
                    type: string
                  startedAt:
                    description: When the pre-flight began (its pod was asked for).
                    format: date-time
                    nullable: true
                    type: string
                required:
                - phase
                - reason
                - revision
                type: object
              previous:
                description: The previous commander, kept in shadow after a handover until `until`.
                nullable: true
                properties:
                  pod:
                    type: string
                  revision:
                    type: string
                  since:
                    description: When it took command.
                    format: date-time
                    nullable: true
                    type: string
                  term:
                    default: 0
                    description: The term it took command at.
                    format: uint64
                    minimum: 0.0
                    type: integer
                  until:
                    description: 'For the previous commander: when it is let go.'
                    format: date-time
                    nullable: true
                    type: string
                required:
                - pod
                - revision
                type: object
              rosMaster:
                description: The ROS master pod.
                nullable: true
                properties:
                  hostIp:
                    description: IP of the node it runs on (its own IP, with host networking).
                    nullable: true
                    type: string
                  name:
                    description: Name of the pod.
                    type: string
                  nodeName:
                    description: Node it runs on.
                    nullable: true
                    type: string
                  phase:
                    description: 'Pod phase: Pending, Running, Succeeded, Failed or Unknown.'
                    nullable: true
                    type: string
                  ready:
                    description: Whether all its containers are ready.
                    type: boolean
                  restarts:
                    description: Container restarts.
                    format: int32
                    type: integer
                  waitingReason:
                    description: Why it is not ready, when the kubelet says (for example ImagePullBackOff, CrashLoopBackOff).
                    nullable: true
                    type: string
                required:
                - name
                - ready
                - restarts
                type: object
              rosMasterUri:
                description: URI of the ROS master the controller is registered with.
                nullable: true
                type: string
              shadow:
                description: The MPC pod in shadow, when there is one.
                nullable: true
                properties:
                  hostIp:
                    description: IP of the node it runs on (its own IP, with host networking).
                    nullable: true
                    type: string
                  name:
                    description: Name of the pod.
                    type: string
                  nodeName:
                    description: Node it runs on.
                    nullable: true
                    type: string
                  phase:
                    description: 'Pod phase: Pending, Running, Succeeded, Failed or Unknown.'
                    nullable: true
                    type: string
                  ready:
                    description: Whether all its containers are ready.
                    type: boolean
                  restarts:
                    description: Container restarts.
                    format: int32
                    type: integer
                  waitingReason:
                    description: Why it is not ready, when the kubelet says (for example ImagePullBackOff, CrashLoopBackOff).
                    nullable: true
                    type: string
                required:
                - name
                - ready
                - restarts
                type: object
              shadowRevision:
                description: |-
                  A revision running in shadow beside it: under pre-flight, or the previous one kept
                  for a hand-back.
                nullable: true
                type: string
              stableRevision:
                description: 'The last revision that met its SLOs for a whole analysis period: what a rollback puts back.'
                nullable: true
                type: string
              standby:
                description: 'The hot standby: its pod, and whether it is armed.'
                nullable: true
                properties:
                  armed:
                    default: false
                    description: 'Armed for the commander''s term: it takes command if the topic falls silent.'
                    type: boolean
                  guardedTerm:
                    format: uint64
                    minimum: 0.0
                    nullable: true
                    type: integer
                  lastEvaluation:
                    description: 'Its last SLO evaluation in shadow: a standby failing its SLOs is disarmed.'
                    nullable: true
                    properties:
                      countedAs:
                        description: 'What it counted as after `slo.noData`: Pass, Fail or Inconclusive.'
                        type: string
                      measurements:
                        description: 'Each evaluated SLO: measured against threshold.'
                        items:
                          description: One SLO measured against its threshold.
                          properties:
                            measured:
                              description: The measured value (a Go duration or a ratio), unset without enough samples.
                              nullable: true
                              type: string
                            samples:
                              description: 'Samples (for the ratio: control steps) in the window.'
                              format: uint64
                              minimum: 0.0
                              type: integer
                            slo:
                              description: |-
                                executionP99, uplinkP99, downlinkP99, deadlineMissRatio, trackingErrorP99,
                                fallbackRatio or solverFailureRatio.
                              type: string
                            threshold:
                              description: The objective (a Go duration or a ratio).
                              type: string
                            verdict:
                              description: Pass, Fail, Inconclusive, or NotMeasured (an objective a shadow cannot measure).
                              type: string
                          required:
                          - samples
                          - slo
                          - threshold
                          - verdict
                          type: object
                        type: array
                      message:
                        description: One line with the numbers.
                        type: string
                      time:
                        description: When it was made.
                        format: date-time
                        type: string
                      verdict:
                        description: Pass, Fail or Inconclusive, as measured.
                        type: string
                    required:
                    - countedAs
                    - message
                    - time
                    - verdict
                    type: object
                  message:
                    default: ''
                    type: string
                  node:
                    description: The node it runs on.
                    nullable: true
                    type: string
                  pod:
                    description: Its pod and revision (none while it is being made).
                    nullable: true
                    type: string
                  reason:
                    description: Why it is not armed, in one word (the StandbyReady reason), and in words.
                    type: string
                  revision:
                    nullable: true
                    type: string
                required:
                - reason
                type: object
              term:
                description: |-
                  The highest command term the operator has handed out; every takeover carries a
                  larger one, so a stale request cannot move command.
                format: uint64
                minimum: 0.0
                type: integer
              updateRevision:
                description: The revision the spec asks for.
                nullable: true
                type: string
            type: object
        required:
        - spec
        title: MpcController
        type: object
        x-kubernetes-validations:
        - message: 'metadata.name must be at most 63 characters: it is the value of the edgempc.io/mpccontroller label on every pod, ConfigMap and ControllerRevision the operator makes'
          rule: self.metadata.name.size() <= 63
    served: true
    storage: true
    subresources:
      status: {}
