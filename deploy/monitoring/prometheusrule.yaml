# Alerts of edge-mpc, for the prometheus-operator (kube-prometheus-stack picks
# PrometheusRules by its release label: set `release` to your Helm release's name, or
# set prometheus.prometheusSpec.ruleSelectorNilUsesHelmValues=false). Without the
# prometheus-operator, `.spec` is a plain Prometheus rule file:
#   yq '.spec' deploy/monitoring/prometheusrule.yaml > edge-mpc-rules.yaml
#
# The series come from the scrape jobs of podmonitor.yaml: `edge-mpc-operator` (the
# operator's replicas, metrics edge_mpc_operator_*, operator/src/metrics.rs) and
# `edge-mpc-controller` (every MPC pod, metrics edge_mpc_*,
# controller-image/controller/src/telemetry.rs), with the target labels namespace, pod,
# mpccontroller, revision, slot, standby and node. operator/tests/monitoring.rs parses
# every expression and checks each metric against the metrics the code registers.
apiVersion: monitoring.coreos.com/v1
kind: PrometheusRule
metadata:
  name: edge-mpc
  labels:
    app.kubernetes.io/part-of: edge-mpc
    release: kube-prometheus-stack
spec:
  groups:
    - name: edge-mpc-operator
      interval: 30s
      rules:
        - alert: EdgeMpcLatencySLOBreached
          expr: |
            max by (namespace, mpccontroller) (
              edge_mpc_operator_condition{job="edge-mpc-operator", condition="SLOsMet", status="False", reason="LatencySLOBreached"}
            ) == 1
          for: 1m
          labels:
            severity: critical
          annotations:
            summary: "MpcController {{ $labels.namespace }}/{{ $labels.mpccontroller }} breaches its latency SLOs"
            description: >-
              The revision that commands {{ $labels.namespace }}/{{ $labels.mpccontroller }} failed
              slo.consecutiveBreaches SLO evaluations in a row and has stayed in breach for a minute
              (condition SLOsMet False, reason LatencySLOBreached): the stable revision itself breaches,
              there is no stable revision to roll back to, or rollout.autoRollback is false. The UAV is
              flown by a controller that misses its objectives (execution, uplink, downlink p99, deadline
              misses, tracking error, fallbacks or solver failures).
            runbook: |
              kubectl mpc status {{ $labels.mpccontroller }} -n {{ $labels.namespace }}
              kubectl describe mpc {{ $labels.mpccontroller }} -n {{ $labels.namespace }}    # SLOsMet and Degraded carry the measurements against their thresholds
              kubectl get mpc {{ $labels.mpccontroller }} -n {{ $labels.namespace }} -o jsonpath='{.status.analysis.lastEvaluation}'
              Which objective fails says where to look: d1/d3 the UAV's link, d2 and deadline misses the node's CPU
              (the dashboard's delay panels). Put the previous revision back with `kubectl mpc undo`, or fix the spec.

        - alert: EdgeMpcRolledBack
          expr: |
            sum(increase(edge_mpc_operator_rollbacks_total{job="edge-mpc-operator"}[10m])) > 0
          for: 0s
          labels:
            severity: warning
          annotations:
            summary: "An MpcController was rolled back to its stable revision"
            description: >-
              The operator rolled back {{ $value | humanize }} time(s) in the last 10 minutes: a new
              revision breached its latency SLOs once it commanded, and command was handed back to the
              stable revision. The failed revision (status.failedRevision) is not run again until the spec
              changes or it is retried.
            runbook: |
              kubectl get mpc -A -o wide                                # PHASE RolledBack
              kubectl mpc status NAME -n NAMESPACE
              kubectl describe mpc NAME -n NAMESPACE                    # RolledBack condition and status.lastRollback: from, to, the measurements
              kubectl get events -n NAMESPACE --field-selector reason=RolledBack
              Fix the spec, or run the failed revision again: kubectl mpc retry NAME -n NAMESPACE
              (kubectl annotate mpc NAME -n NAMESPACE edgempc.io/retry="$(date +%s)" --overwrite).

        - alert: EdgeMpcStandbyNotReady
          expr: |
            max by (namespace, mpccontroller) (
              edge_mpc_operator_condition{job="edge-mpc-operator", condition="StandbyReady", status="False"}
            ) == 1
          for: 5m
          labels:
            severity: warning
          annotations:
            summary: "The hot standby of {{ $labels.namespace }}/{{ $labels.mpccontroller }} is not ready"
            description: >-
              {{ $labels.namespace }}/{{ $labels.mpccontroller }} asks for a hot standby (spec.standby.enabled)
              but none has been armed and able to take command for 5 minutes (StandbyReady False, reason
              {{ with printf `edge_mpc_operator_condition{job="edge-mpc-operator",condition="StandbyReady",status="False",namespace="%s",mpccontroller="%s"}` $labels.namespace $labels.mpccontroller | query }}{{ . | first | label "reason" }}{{ end }}).
              If the commanding controller dies or hangs now, the UAV gets no command until Kubernetes
              restarts it (seconds) instead of after standby.failoverAfter.
            runbook: |
              kubectl mpc status {{ $labels.mpccontroller }} -n {{ $labels.namespace }}
              kubectl describe mpc {{ $labels.mpccontroller }} -n {{ $labels.namespace }}    # StandbyReady: Creating, Starting (the pod's failure), Arming, Unable, Held, SLOsFailing, NoCommander
              kubectl get pods -n {{ $labels.namespace }} -l edgempc.io/mpccontroller={{ $labels.mpccontroller }},edgempc.io/standby=true -o wide
              Starting with Unschedulable and antiAffinity Required: the cluster has no second node for it.

        - alert: EdgeMpcFailedOver
          expr: |
            sum(increase(edge_mpc_operator_failovers_total{job="edge-mpc-operator"}[10m])) > 0
          for: 0s
          labels:
            severity: warning
          annotations:
            summary: "A hot standby took command: its commander went silent"
            description: >-
              {{ $value | humanize }} failover(s) in the last 10 minutes: the command topic of an
              MpcController fell silent for standby.failoverAfter (the commanding controller crashed,
              was OOM-killed, hung or lost its node) and the armed standby took command by itself.
            runbook: |
              kubectl get mpc -A -o wide
              kubectl describe mpc NAME -n NAMESPACE                    # status.lastFailover: from, to, the gap, the silence
              kubectl get events -n NAMESPACE --field-selector reason=FailedOver
              kubectl get pods -n NAMESPACE -l edgempc.io/mpccontroller=NAME -o wide    # restarts, the old commander's node
              kubectl logs -n NAMESPACE POD --previous                   # the old commander's last words

        - alert: EdgeMpcHandoverRefused
          expr: |
            sum(increase(edge_mpc_operator_handover_refusals_total{job="edge-mpc-operator"}[15m])) > 3
          for: 0s
          labels:
            severity: warning
          annotations:
            summary: "Handovers between MPC pods keep failing"
            description: >-
              {{ $value | humanize }} takeover calls failed or were refused in the last 15 minutes. The
              commanding controller flies on, but the new revision (or the hand-back of a rollback) does
              not take command: the incoming pod cannot reach the outgoing one, a term is stale, or the
              yield answer comes too late.
            runbook: |
              kubectl get mpc -A -o wide                                # PHASE HandingOver
              kubectl mpc status NAME -n NAMESPACE
              kubectl get mpc NAME -n NAMESPACE -o jsonpath='{.status.handover}'
              kubectl logs -n edge-mpc-system deploy/edge-mpc-operator | grep -i takeover
              Each MPC pod's /status (role, term, last_handover) on its node's port metricsPort + slot.

        - alert: EdgeMpcReconcileFailing
          expr: |
            sum(rate(edge_mpc_operator_reconciles_total{job="edge-mpc-operator", result!="ok"}[10m]))
              /
            sum(rate(edge_mpc_operator_reconciles_total{job="edge-mpc-operator"}[10m]))
              > 0.2
          for: 15m
          labels:
            severity: warning
          annotations:
            summary: "The edge-mpc operator's reconciles fail"
            description: >-
              {{ $value | humanizePercentage }} of the operator's reconcile passes failed over the last
              10 minutes, for 15 minutes: it cannot apply pods, ConfigMaps or status (API errors, RBAC,
              a webhook). The controllers fly on, but nothing is repaired or rolled out, and the
              per-MpcController condition series go stale.
            runbook: |
              kubectl logs -n edge-mpc-system deploy/edge-mpc-operator
              kubectl get events -A --field-selector reason=ReconcileFailed
              kubectl auth can-i --list --as system:serviceaccount:edge-mpc-system:edge-mpc-operator

        - alert: EdgeMpcOperatorNotLeading
          expr: |
            absent(edge_mpc_operator_leader{job="edge-mpc-operator"} == 1)
          for: 2m
          labels:
            severity: critical
          annotations:
            summary: "No edge-mpc operator replica holds the leader lease"
            description: >-
              For 2 minutes no operator replica has reported edge_mpc_operator_leader 1
              ({{ with query `count(edge_mpc_operator_leader{job="edge-mpc-operator"})` }}{{ . | first | value | humanize }}{{ else }}no{{ end }}
              replica(s) scraped as job edge-mpc-operator): the replicas are down, cannot take the Lease,
              or are not scraped.
              Nothing reconciles: no rollout, rollback, repair or new standby. Failovers between the
              controllers still work without the operator.
            runbook: |
              kubectl get pods -n edge-mpc-system -l app.kubernetes.io/name=edge-mpc-operator
              kubectl get lease -n edge-mpc-system edge-mpc-operator -o yaml    # holderIdentity, renewTime
              kubectl logs -n edge-mpc-system deploy/edge-mpc-operator
              If the pods run, check the PodMonitor edge-mpc-operator is selected by Prometheus (its targets page).

        - alert: EdgeMpcOperatorSplitBrain
          expr: |
            sum(edge_mpc_operator_leader{job="edge-mpc-operator"}) > 1
          for: 1m
          labels:
            severity: warning
          annotations:
            summary: "{{ $value }} edge-mpc operator replicas say they lead"
            description: >-
              {{ $value }} replicas have reported edge_mpc_operator_leader 1 for a minute. A replica
              that loses the Lease exits, so this should not last; the terms of the handover protocol keep
              two reconcilers from moving command twice, but they fight over pods and status.
            runbook: |
              kubectl get lease -n edge-mpc-system edge-mpc-operator -o yaml
              kubectl get pods -n edge-mpc-system -l app.kubernetes.io/name=edge-mpc-operator -o wide
              Delete the replica that is not the Lease's holderIdentity: kubectl delete pod -n edge-mpc-system POD

    - name: edge-mpc-controller
      interval: 30s
      rules:
        - alert: EdgeMpcCommanderSilent
          expr: |
            (
              edge_mpc_last_command_age_seconds{job="edge-mpc-controller"}
                > 10 * edge_mpc_control_period_seconds{job="edge-mpc-controller"}
            )
            and on (namespace, pod)
            (edge_mpc_role{job="edge-mpc-controller"} == 1)
          for: 1m
          labels:
            severity: critical
          annotations:
            summary: "The commanding MPC pod {{ $labels.namespace }}/{{ $labels.pod }} sends no command"
            description: >-
              {{ $labels.pod }} ({{ $labels.namespace }}/{{ $labels.mpccontroller }}, revision
              {{ $labels.revision }}, node {{ $labels.node }}) reports role active but had published no
              command for {{ $value | humanizeDuration }} at its last scrape, more than 10 control
              periods, and so for a minute: its control loop hangs while its HTTP server answers.
              Unless a standby took command (then the two disagree on who commands), the UAV gets no
              command.
            runbook: |
              kubectl mpc status {{ $labels.mpccontroller }} -n {{ $labels.namespace }}
              kubectl describe mpc {{ $labels.mpccontroller }} -n {{ $labels.namespace }}
              kubectl logs -n {{ $labels.namespace }} {{ $labels.pod }}
              Delete the pod (kubectl delete pod -n {{ $labels.namespace }} {{ $labels.pod }}): a standby fails over,
              or the operator hands command to another ready pod.

        - alert: EdgeMpcNoCommander
          expr: |
            max by (namespace, mpccontroller) (edge_mpc_role{job="edge-mpc-controller"}) == 0
          for: 1m
          labels:
            severity: critical
          annotations:
            summary: "No MPC pod of {{ $labels.namespace }}/{{ $labels.mpccontroller }} commands"
            description: >-
              Every scraped MPC pod of {{ $labels.namespace }}/{{ $labels.mpccontroller }} has reported
              role shadow for a minute: nobody publishes commands to the UAV. The operator hands command
              to a ready pod when none commands; it has not (it does not lead, its takeover calls fail,
              or no pod is ready).
            runbook: |
              kubectl mpc status {{ $labels.mpccontroller }} -n {{ $labels.namespace }}
              kubectl describe mpc {{ $labels.mpccontroller }} -n {{ $labels.namespace }}    # Ready, Progressing, status.handover
              kubectl get pods -n {{ $labels.namespace }} -l edgempc.io/mpccontroller={{ $labels.mpccontroller }} -o wide
              kubectl logs -n edge-mpc-system deploy/edge-mpc-operator

        - alert: EdgeMpcTwoCommanders
          expr: |
            count by (namespace, mpccontroller) (edge_mpc_role{job="edge-mpc-controller"} == 1) > 1
          for: 1m
          labels:
            severity: critical
          annotations:
            summary: "{{ $value }} MPC pods of {{ $labels.namespace }}/{{ $labels.mpccontroller }} say they command"
            description: >-
              {{ $value }} MPC pods of {{ $labels.namespace }}/{{ $labels.mpccontroller }} have reported role
              active for a minute. Fencing ends an overlap within a control period, so one of them is
              stuck (a control loop that hangs while its HTTP server answers, or cut off from the command
              topic and so unable to see the other's commands).
            runbook: |
              kubectl mpc status {{ $labels.mpccontroller }} -n {{ $labels.namespace }}
              kubectl get mpc {{ $labels.mpccontroller }} -n {{ $labels.namespace }} -o jsonpath='{.status.commanding}'
              kubectl get pods -n {{ $labels.namespace }} -l edgempc.io/mpccontroller={{ $labels.mpccontroller }} -o wide
              Delete the pod that is not status.commanding; look at its node's network.

        - alert: EdgeMpcDeadlineMisses
          expr: |
            (
              sum by (namespace, mpccontroller, pod) (rate(edge_mpc_deadline_misses_total{job="edge-mpc-controller"}[5m]))
                /
              sum by (namespace, mpccontroller, pod) (rate(edge_mpc_steps_total{job="edge-mpc-controller"}[5m]))
            ) > 0.05
            and on (namespace, pod)
            (edge_mpc_role{job="edge-mpc-controller"} == 1)
          for: 10m
          labels:
            severity: warning
          annotations:
            summary: "The commanding MPC pod {{ $labels.namespace }}/{{ $labels.pod }} misses its deadlines"
            description: >-
              {{ $value | humanizePercentage }} of the control steps of {{ $labels.pod }}
              ({{ $labels.namespace }}/{{ $labels.mpccontroller }}) sent their command after the step's
              period, over 5 minutes, for 10 minutes. The SLO analysis judges this against
              spec.slo.deadlineMissRatio; this alert says it lasts.
            runbook: |
              kubectl mpc status {{ $labels.mpccontroller }} -n {{ $labels.namespace }}
              kubectl top pod -n {{ $labels.namespace }} {{ $labels.pod }}
              kubectl describe node $(kubectl get pod -n {{ $labels.namespace }} {{ $labels.pod }} -o jsonpath='{.spec.nodeName}')
              The dashboard's d2 execution and solve time panels: a loaded node (CPU steal, other pods) or a horizon too long for the solver.

        - alert: EdgeMpcControllerDown
          expr: |
            up{job="edge-mpc-controller"} == 0
          for: 2m
          labels:
            severity: warning
          annotations:
            summary: "MPC pod {{ $labels.namespace }}/{{ $labels.pod }} cannot be scraped"
            description: >-
              Prometheus has not been able to read /metrics of {{ $labels.pod }}
              ({{ $labels.namespace }}/{{ $labels.mpccontroller }}, node {{ $labels.node }}) for 2 minutes:
              the process hangs or is paused, its node is lost, or its host port cannot be reached from
              Prometheus. A commanding pod in that state sends no command either.
            runbook: |
              kubectl get pods -n {{ $labels.namespace }} {{ $labels.pod }} -o wide
              kubectl describe pod -n {{ $labels.namespace }} {{ $labels.pod }}
              kubectl mpc status {{ $labels.mpccontroller }} -n {{ $labels.namespace }}
              The pods use host networking: their port (spec.controller.metricsPort + slot) must be open on the node to Prometheus.
