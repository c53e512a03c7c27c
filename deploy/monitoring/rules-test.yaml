# Unit tests of the alerts of prometheusrule.yaml, for `promtool test rules`: for every
# alert, series on which it fires (with the labels and the annotations Prometheus gives
# it) and close ones on which it must not (below its threshold, shorter than its `for`,
# a shadow pod, a lease handed over in time).
#
# promtool reads the PrometheusRule's `.spec`, a plain rule file, as edge-mpc-rules.yaml
# next to this file. operator/tests/monitoring.rs writes both into a temporary directory
# and runs promtool (scripts/promtool.sh finds or fetches it); by hand:
#   d=$(mktemp -d); yq '.spec' deploy/monitoring/prometheusrule.yaml > $d/edge-mpc-rules.yaml
#   cp deploy/monitoring/rules-test.yaml $d/ && $(scripts/promtool.sh) test rules $d/rules-test.yaml
#
# The series are the ones the code exports (operator/src/metrics.rs,
# controller-image/controller/src/telemetry.rs) with the labels the scrape of
# podmonitor.yaml gives them: job, instance, namespace, pod, container, endpoint, and for
# the MPC pods mpccontroller, revision, slot, standby, node. monitoring.rs checks every
# series here against the registries, and that every alert has a case that fires and one
# that does not. Samples every 15 s (the PodMonitors' interval); the rules are evaluated
# every 30 s (the groups' interval).
#
# The pods: the operator's two replicas edge-mpc-operator-6c9f7b8d5-4xk2p (10.244.0.12)
# and -9qmzt (10.244.0.13) in edge-mpc-system; the MpcController flight/hb with its
# commanding pod hb-mpc-7f9c2d4e (slot 0, node edge-1, 192.0.2.10) and its hot standby
# hb-mpc-7f9c2d4e-s1 (slot 1, node edge-2, 192.0.2.11).

rule_files:
  - edge-mpc-rules.yaml

evaluation_interval: 30s

tests:
  # ---------------------------------------------------------------- operator alerts

  - name: EdgeMpcLatencySLOBreached fires after 1m of LatencySLOBreached
    interval: 15s
    input_series:
      - series: 'edge_mpc_operator_condition{job="edge-mpc-operator", instance="10.244.0.12:8080", namespace="flight", pod="edge-mpc-operator-6c9f7b8d5-4xk2p", container="operator", endpoint="http", mpccontroller="hb", condition="SLOsMet", status="False", reason="LatencySLOBreached"}'
        values: '1x10'
    alert_rule_test:
      - eval_time: 30s
        alertname: EdgeMpcLatencySLOBreached
        exp_alerts: []
      - eval_time: 1m
        alertname: EdgeMpcLatencySLOBreached
        exp_alerts:
          - exp_labels:
              severity: critical
              namespace: flight
              mpccontroller: hb
            exp_annotations:
              summary: "MpcController flight/hb breaches its latency SLOs"
              description: >-
                The revision that commands flight/hb failed slo.consecutiveBreaches SLO evaluations
                in a row and has stayed in breach for a minute (condition SLOsMet False, reason
                LatencySLOBreached): the stable revision itself breaches, there is no stable revision
                to roll back to, or rollout.autoRollback is false. The UAV is flown by a controller
                that misses its objectives (execution, uplink, downlink p99, deadline misses, tracking
                error, fallbacks or solver failures).
              runbook: |
                kubectl mpc status hb -n flight
                kubectl describe mpc hb -n flight    # SLOsMet and Degraded carry the measurements against their thresholds
                kubectl get mpc hb -n flight -o jsonpath='{.status.analysis.lastEvaluation}'
                Which objective fails says where to look: d1/d3 the UAV's link, d2 and deadline misses the node's CPU
                (the dashboard's delay panels). Put the previous revision back with `kubectl mpc undo`, or fix the spec.

  - name: EdgeMpcLatencySLOBreached does not fire while the SLOs only fail (SLOFailing, before the rollback decision)
    interval: 15s
    input_series:
      - series: 'edge_mpc_operator_condition{job="edge-mpc-operator", instance="10.244.0.12:8080", namespace="flight", pod="edge-mpc-operator-6c9f7b8d5-4xk2p", container="operator", endpoint="http", mpccontroller="hb", condition="SLOsMet", status="False", reason="SLOFailing"}'
        values: '1x20'
    alert_rule_test:
      - eval_time: 5m
        alertname: EdgeMpcLatencySLOBreached
        exp_alerts: []

  - name: EdgeMpcRolledBack fires on a rollback and stops 10m later
    interval: 15s
    input_series:
      # The leader counts; the other replica does not reconcile.
      - series: 'edge_mpc_operator_rollbacks_total{job="edge-mpc-operator", instance="10.244.0.12:8080", namespace="edge-mpc-system", pod="edge-mpc-operator-6c9f7b8d5-4xk2p", container="operator", endpoint="http"}'
        values: '0 0 0 0 1x44'
      - series: 'edge_mpc_operator_rollbacks_total{job="edge-mpc-operator", instance="10.244.0.13:8080", namespace="edge-mpc-system", pod="edge-mpc-operator-6c9f7b8d5-9qmzt", container="operator", endpoint="http"}'
        values: '0x48'
    alert_rule_test:
      - eval_time: 30s
        alertname: EdgeMpcRolledBack
        exp_alerts: []
      - eval_time: 1m
        alertname: EdgeMpcRolledBack
        exp_alerts:
          - exp_labels:
              severity: warning
            exp_annotations:
              summary: "An MpcController was rolled back to its stable revision"
              description: >-
                The operator rolled back 1 time(s) in the last 10 minutes: a new revision breached
                its latency SLOs once it commanded, and command was handed back to the stable
                revision. The failed revision (status.failedRevision) is not run again until the spec
                changes or it is retried.
              runbook: |
                kubectl get mpc -A -o wide                                # PHASE RolledBack
                kubectl mpc status NAME -n NAMESPACE
                kubectl describe mpc NAME -n NAMESPACE                    # RolledBack condition and status.lastRollback: from, to, the measurements
                kubectl get events -n NAMESPACE --field-selector reason=RolledBack
                Fix the spec, or run the failed revision again: kubectl mpc retry NAME -n NAMESPACE
                (kubectl annotate mpc NAME -n NAMESPACE edgempc.io/retry="$(date +%s)" --overwrite).
      - eval_time: 11m
        alertname: EdgeMpcRolledBack
        exp_alerts: []

  - name: EdgeMpcStandbyNotReady fires after 5m, across a change of reason
    interval: 15s
    input_series:
      # Creating for 2 minutes, then Starting: the series of the old reason ends.
      - series: 'edge_mpc_operator_condition{job="edge-mpc-operator", instance="10.244.0.12:8080", namespace="flight", pod="edge-mpc-operator-6c9f7b8d5-4xk2p", container="operator", endpoint="http", mpccontroller="hb", condition="StandbyReady", status="False", reason="Creating"}'
        values: '1x7 stale'
      - series: 'edge_mpc_operator_condition{job="edge-mpc-operator", instance="10.244.0.12:8080", namespace="flight", pod="edge-mpc-operator-6c9f7b8d5-4xk2p", container="operator", endpoint="http", mpccontroller="hb", condition="StandbyReady", status="False", reason="Starting"}'
        values: '_x8 1x20'
      # An MpcController whose standby is armed.
      - series: 'edge_mpc_operator_condition{job="edge-mpc-operator", instance="10.244.0.12:8080", namespace="flight", pod="edge-mpc-operator-6c9f7b8d5-4xk2p", container="operator", endpoint="http", mpccontroller="circle", condition="StandbyReady", status="True", reason="Armed"}'
        values: '1x28'
    alert_rule_test:
      - eval_time: 4m30s
        alertname: EdgeMpcStandbyNotReady
        exp_alerts: []
      - eval_time: 5m
        alertname: EdgeMpcStandbyNotReady
        exp_alerts:
          - exp_labels:
              severity: warning
              namespace: flight
              mpccontroller: hb
            exp_annotations:
              summary: "The hot standby of flight/hb is not ready"
              description: >-
                flight/hb asks for a hot standby (spec.standby.enabled) but none has been armed and
                able to take command for 5 minutes (StandbyReady False, reason Starting). If the
                commanding controller dies or hangs now, the UAV gets no command until Kubernetes
                restarts it (seconds) instead of after standby.failoverAfter.
              runbook: |
                kubectl mpc status hb -n flight
                kubectl describe mpc hb -n flight    # StandbyReady: Creating, Starting (the pod's failure), Arming, Unable, Held, SLOsFailing, NoCommander
                kubectl get pods -n flight -l edgempc.io/mpccontroller=hb,edgempc.io/standby=true -o wide
                Starting with Unschedulable and antiAffinity Required: the cluster has no second node for it.

  - name: EdgeMpcFailedOver fires on failovers and stops 10m later
    interval: 15s
    input_series:
      - series: 'edge_mpc_operator_failovers_total{job="edge-mpc-operator", instance="10.244.0.12:8080", namespace="edge-mpc-system", pod="edge-mpc-operator-6c9f7b8d5-4xk2p", container="operator", endpoint="http"}'
        values: '0 0 0 0 2x44'
    alert_rule_test:
      - eval_time: 30s
        alertname: EdgeMpcFailedOver
        exp_alerts: []
      - eval_time: 1m
        alertname: EdgeMpcFailedOver
        exp_alerts:
          - exp_labels:
              severity: warning
            exp_annotations:
              summary: "A hot standby took command: its commander went silent"
              description: >-
                2 failover(s) in the last 10 minutes: the command topic of an MpcController fell
                silent for standby.failoverAfter (the commanding controller crashed, was OOM-killed,
                hung or lost its node) and the armed standby took command by itself.
              runbook: |
                kubectl get mpc -A -o wide
                kubectl describe mpc NAME -n NAMESPACE                    # status.lastFailover: from, to, the gap, the silence
                kubectl get events -n NAMESPACE --field-selector reason=FailedOver
                kubectl get pods -n NAMESPACE -l edgempc.io/mpccontroller=NAME -o wide    # restarts, the old commander's node
                kubectl logs -n NAMESPACE POD --previous                   # the old commander's last words
      - eval_time: 11m
        alertname: EdgeMpcFailedOver
        exp_alerts: []

  - name: EdgeMpcHandoverRefused fires on the 4th refusal in 15m
    interval: 15s
    input_series:
      - series: 'edge_mpc_operator_handover_refusals_total{job="edge-mpc-operator", instance="10.244.0.12:8080", namespace="edge-mpc-system", pod="edge-mpc-operator-6c9f7b8d5-4xk2p", container="operator", endpoint="http"}'
        values: '0 1 2 3 4x20'
    alert_rule_test:
      - eval_time: 30s
        alertname: EdgeMpcHandoverRefused
        exp_alerts: []
      - eval_time: 1m
        alertname: EdgeMpcHandoverRefused
        exp_alerts:
          - exp_labels:
              severity: warning
            exp_annotations:
              summary: "Handovers between MPC pods keep failing"
              description: >-
                4 takeover calls failed or were refused in the last 15 minutes. The commanding
                controller flies on, but the new revision (or the hand-back of a rollback) does not
                take command: the incoming pod cannot reach the outgoing one, a term is stale, or the
                yield answer comes too late.
              runbook: |
                kubectl get mpc -A -o wide                                # PHASE HandingOver
                kubectl mpc status NAME -n NAMESPACE
                kubectl get mpc NAME -n NAMESPACE -o jsonpath='{.status.handover}'
                kubectl logs -n edge-mpc-system deploy/edge-mpc-operator | grep -i takeover
                Each MPC pod's /status (role, term, last_handover) on its node's port metricsPort + slot.

  - name: EdgeMpcHandoverRefused does not fire on 3 refusals in 15m
    interval: 15s
    input_series:
      - series: 'edge_mpc_operator_handover_refusals_total{job="edge-mpc-operator", instance="10.244.0.12:8080", namespace="edge-mpc-system", pod="edge-mpc-operator-6c9f7b8d5-4xk2p", container="operator", endpoint="http"}'
        values: '0 1 2 3x20'
    alert_rule_test:
      - eval_time: 5m
        alertname: EdgeMpcHandoverRefused
        exp_alerts: []

  - name: EdgeMpcReconcileFailing fires when 25% of the reconciles fail for 15m
    interval: 15s
    input_series:
      - series: 'edge_mpc_operator_reconciles_total{job="edge-mpc-operator", instance="10.244.0.12:8080", namespace="edge-mpc-system", pod="edge-mpc-operator-6c9f7b8d5-4xk2p", container="operator", endpoint="http", result="ok"}'
        values: '0+3x70'
      - series: 'edge_mpc_operator_reconciles_total{job="edge-mpc-operator", instance="10.244.0.12:8080", namespace="edge-mpc-system", pod="edge-mpc-operator-6c9f7b8d5-4xk2p", container="operator", endpoint="http", result="api"}'
        values: '0+1x70'
    alert_rule_test:
      # Pending from 30s (the first evaluation with two samples in the window).
      - eval_time: 15m
        alertname: EdgeMpcReconcileFailing
        exp_alerts: []
      - eval_time: 15m30s
        alertname: EdgeMpcReconcileFailing
        exp_alerts:
          - exp_labels:
              severity: warning
            exp_annotations:
              summary: "The edge-mpc operator's reconciles fail"
              description: >-
                25% of the operator's reconcile passes failed over the last 10 minutes, for 15
                minutes: it cannot apply pods, ConfigMaps or status (API errors, RBAC, a webhook). The
                controllers fly on, but nothing is repaired or rolled out, and the per-MpcController
                condition series go stale.
              runbook: |
                kubectl logs -n edge-mpc-system deploy/edge-mpc-operator
                kubectl get events -A --field-selector reason=ReconcileFailed
                kubectl auth can-i --list --as system:serviceaccount:edge-mpc-system:edge-mpc-operator

  - name: EdgeMpcReconcileFailing does not fire when 1 reconcile in 6 fails
    interval: 15s
    input_series:
      - series: 'edge_mpc_operator_reconciles_total{job="edge-mpc-operator", instance="10.244.0.12:8080", namespace="edge-mpc-system", pod="edge-mpc-operator-6c9f7b8d5-4xk2p", container="operator", endpoint="http", result="ok"}'
        values: '0+5x70'
      - series: 'edge_mpc_operator_reconciles_total{job="edge-mpc-operator", instance="10.244.0.12:8080", namespace="edge-mpc-system", pod="edge-mpc-operator-6c9f7b8d5-4xk2p", container="operator", endpoint="http", result="api"}'
        values: '0+1x70'
    alert_rule_test:
      - eval_time: 17m
        alertname: EdgeMpcReconcileFailing
        exp_alerts: []

  - name: EdgeMpcOperatorNotLeading fires when both replicas follow for 2m
    interval: 15s
    input_series:
      - series: 'edge_mpc_operator_leader{job="edge-mpc-operator", instance="10.244.0.12:8080", namespace="edge-mpc-system", pod="edge-mpc-operator-6c9f7b8d5-4xk2p", container="operator", endpoint="http"}'
        values: '0x10'
      - series: 'edge_mpc_operator_leader{job="edge-mpc-operator", instance="10.244.0.13:8080", namespace="edge-mpc-system", pod="edge-mpc-operator-6c9f7b8d5-9qmzt", container="operator", endpoint="http"}'
        values: '0x10'
    alert_rule_test:
      - eval_time: 1m30s
        alertname: EdgeMpcOperatorNotLeading
        exp_alerts: []
      - eval_time: 2m
        alertname: EdgeMpcOperatorNotLeading
        exp_alerts:
          - exp_labels:
              severity: critical
            exp_annotations:
              summary: &not-leading-summary "No edge-mpc operator replica holds the leader lease"
              description: >-
                For 2 minutes no operator replica has reported edge_mpc_operator_leader 1 (2
                replica(s) scraped as job edge-mpc-operator): the replicas are down, cannot take the
                Lease, or are not scraped. Nothing reconciles: no rollout, rollback, repair or new
                standby. Failovers between the controllers still work without the operator.
              runbook: &not-leading-runbook |
                kubectl get pods -n edge-mpc-system -l app.kubernetes.io/name=edge-mpc-operator
                kubectl get lease -n edge-mpc-system edge-mpc-operator -o yaml    # holderIdentity, renewTime
                kubectl logs -n edge-mpc-system deploy/edge-mpc-operator
                If the pods run, check the PodMonitor edge-mpc-operator is selected by Prometheus (its targets page).

  - name: EdgeMpcOperatorNotLeading fires when no replica is scraped
    interval: 15s
    input_series:
      - series: 'up{job="edge-mpc-operator", instance="10.244.0.12:8080", namespace="edge-mpc-system", pod="edge-mpc-operator-6c9f7b8d5-4xk2p", container="operator", endpoint="http"}'
        values: '0x10'
      - series: 'up{job="edge-mpc-operator", instance="10.244.0.13:8080", namespace="edge-mpc-system", pod="edge-mpc-operator-6c9f7b8d5-9qmzt", container="operator", endpoint="http"}'
        values: '0x10'
    alert_rule_test:
      - eval_time: 2m
        alertname: EdgeMpcOperatorNotLeading
        exp_alerts:
          - exp_labels:
              severity: critical
            exp_annotations:
              summary: *not-leading-summary
              description: >-
                For 2 minutes no operator replica has reported edge_mpc_operator_leader 1 (no
                replica(s) scraped as job edge-mpc-operator): the replicas are down, cannot take the
                Lease, or are not scraped. Nothing reconciles: no rollout, rollback, repair or new
                standby. Failovers between the controllers still work without the operator.
              runbook: *not-leading-runbook

  - name: EdgeMpcOperatorNotLeading does not fire when the lease changes hands within 2m
    interval: 15s
    input_series:
      # The leader until 60s; the other replica leads from 150s.
      - series: 'edge_mpc_operator_leader{job="edge-mpc-operator", instance="10.244.0.12:8080", namespace="edge-mpc-system", pod="edge-mpc-operator-6c9f7b8d5-4xk2p", container="operator", endpoint="http"}'
        values: '1x4 0x20'
      - series: 'edge_mpc_operator_leader{job="edge-mpc-operator", instance="10.244.0.13:8080", namespace="edge-mpc-system", pod="edge-mpc-operator-6c9f7b8d5-9qmzt", container="operator", endpoint="http"}'
        values: '0x9 1x15'
    alert_rule_test:
      - eval_time: 2m
        alertname: EdgeMpcOperatorNotLeading
        exp_alerts: []
      - eval_time: 4m
        alertname: EdgeMpcOperatorNotLeading
        exp_alerts: []

  - name: EdgeMpcOperatorSplitBrain fires when two replicas lead for 1m
    interval: 15s
    input_series:
      - series: 'edge_mpc_operator_leader{job="edge-mpc-operator", instance="10.244.0.12:8080", namespace="edge-mpc-system", pod="edge-mpc-operator-6c9f7b8d5-4xk2p", container="operator", endpoint="http"}'
        values: '1x10'
      - series: 'edge_mpc_operator_leader{job="edge-mpc-operator", instance="10.244.0.13:8080", namespace="edge-mpc-system", pod="edge-mpc-operator-6c9f7b8d5-9qmzt", container="operator", endpoint="http"}'
        values: '1x10'
    alert_rule_test:
      - eval_time: 30s
        alertname: EdgeMpcOperatorSplitBrain
        exp_alerts: []
      - eval_time: 1m
        alertname: EdgeMpcOperatorSplitBrain
        exp_alerts:
          - exp_labels:
              severity: warning
            exp_annotations:
              summary: "2 edge-mpc operator replicas say they lead"
              description: >-
                2 replicas have reported edge_mpc_operator_leader 1 for a minute. A replica that loses
                the Lease exits, so this should not last; the terms of the handover protocol keep two
                reconcilers from moving command twice, but they fight over pods and status.
              runbook: |
                kubectl get lease -n edge-mpc-system edge-mpc-operator -o yaml
                kubectl get pods -n edge-mpc-system -l app.kubernetes.io/name=edge-mpc-operator -o wide
                Delete the replica that is not the Lease's holderIdentity: kubectl delete pod -n edge-mpc-system POD

  - name: EdgeMpcOperatorSplitBrain does not fire on an overlap shorter than 1m
    interval: 15s
    input_series:
      # The old leader lets go at 45s, after the new one took the lease at 15s.
      - series: 'edge_mpc_operator_leader{job="edge-mpc-operator", instance="10.244.0.12:8080", namespace="edge-mpc-system", pod="edge-mpc-operator-6c9f7b8d5-4xk2p", container="operator", endpoint="http"}'
        values: '1 1 1 0x10'
      - series: 'edge_mpc_operator_leader{job="edge-mpc-operator", instance="10.244.0.13:8080", namespace="edge-mpc-system", pod="edge-mpc-operator-6c9f7b8d5-9qmzt", container="operator", endpoint="http"}'
        values: '0 1x12'
    alert_rule_test:
      - eval_time: 1m
        alertname: EdgeMpcOperatorSplitBrain
        exp_alerts: []
      - eval_time: 2m
        alertname: EdgeMpcOperatorSplitBrain
        exp_alerts: []

  # ---------------------------------------------------------------- controller alerts

  - name: EdgeMpcCommanderSilent fires for the commander, not for its standby
    interval: 15s
    input_series:
      - series: 'edge_mpc_role{job="edge-mpc-controller", instance="192.0.2.10:9100", namespace="flight", pod="hb-mpc-7f9c2d4e", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="0", standby="false", node="edge-1"}'
        values: '1x10'
      - series: 'edge_mpc_control_period_seconds{job="edge-mpc-controller", instance="192.0.2.10:9100", namespace="flight", pod="hb-mpc-7f9c2d4e", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="0", standby="false", node="edge-1"}'
        values: '0.01x10'
      # The control loop hangs after 15s: the age grows by the scrape interval.
      - series: 'edge_mpc_last_command_age_seconds{job="edge-mpc-controller", instance="192.0.2.10:9100", namespace="flight", pod="hb-mpc-7f9c2d4e", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="0", standby="false", node="edge-1"}'
        values: '0.01 0.01 5+15x8'
      # The standby publishes nothing: its age is the time since it started.
      - series: 'edge_mpc_role{job="edge-mpc-controller", instance="192.0.2.11:9101", namespace="flight", pod="hb-mpc-7f9c2d4e-s1", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="1", standby="true", node="edge-2"}'
        values: '0x10'
      - series: 'edge_mpc_control_period_seconds{job="edge-mpc-controller", instance="192.0.2.11:9101", namespace="flight", pod="hb-mpc-7f9c2d4e-s1", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="1", standby="true", node="edge-2"}'
        values: '0.01x10'
      - series: 'edge_mpc_last_command_age_seconds{job="edge-mpc-controller", instance="192.0.2.11:9101", namespace="flight", pod="hb-mpc-7f9c2d4e-s1", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="1", standby="true", node="edge-2"}'
        values: '300+15x10'
    alert_rule_test:
      # Pending from 30s, the first evaluation with an age above 10 periods.
      - eval_time: 1m
        alertname: EdgeMpcCommanderSilent
        exp_alerts: []
      - eval_time: 1m30s
        alertname: EdgeMpcCommanderSilent
        exp_alerts:
          - exp_labels:
              severity: critical
              job: edge-mpc-controller
              instance: 192.0.2.10:9100
              namespace: flight
              pod: hb-mpc-7f9c2d4e
              container: mpc
              endpoint: http
              mpccontroller: hb
              revision: 7f9c2d4e
              slot: "0"
              standby: "false"
              node: edge-1
            exp_annotations:
              summary: "The commanding MPC pod flight/hb-mpc-7f9c2d4e sends no command"
              description: >-
                hb-mpc-7f9c2d4e (flight/hb, revision 7f9c2d4e, node edge-1) reports role active but
                had published no command for 1m 5s at its last scrape, more than 10 control periods,
                and so for a minute: its control loop hangs while its HTTP server answers. Unless a
                standby took command (then the two disagree on who commands), the UAV gets no
                command.
              runbook: |
                kubectl mpc status hb -n flight
                kubectl describe mpc hb -n flight
                kubectl logs -n flight hb-mpc-7f9c2d4e
                Delete the pod (kubectl delete pod -n flight hb-mpc-7f9c2d4e): a standby fails over,
                or the operator hands command to another ready pod.

  - name: EdgeMpcNoCommander fires when every pod is shadow for 1m
    interval: 15s
    input_series:
      - series: 'edge_mpc_role{job="edge-mpc-controller", instance="192.0.2.10:9100", namespace="flight", pod="hb-mpc-7f9c2d4e", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="0", standby="false", node="edge-1"}'
        values: '0x10'
      - series: 'edge_mpc_role{job="edge-mpc-controller", instance="192.0.2.11:9101", namespace="flight", pod="hb-mpc-7f9c2d4e-s1", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="1", standby="true", node="edge-2"}'
        values: '0x10'
    alert_rule_test:
      - eval_time: 30s
        alertname: EdgeMpcNoCommander
        exp_alerts: []
      - eval_time: 1m
        alertname: EdgeMpcNoCommander
        exp_alerts:
          - exp_labels:
              severity: critical
              namespace: flight
              mpccontroller: hb
            exp_annotations:
              summary: "No MPC pod of flight/hb commands"
              description: >-
                Every scraped MPC pod of flight/hb has reported role shadow for a minute: nobody
                publishes commands to the UAV. The operator hands command to a ready pod when none
                commands; it has not (it does not lead, its takeover calls fail, or no pod is ready).
              runbook: |
                kubectl mpc status hb -n flight
                kubectl describe mpc hb -n flight    # Ready, Progressing, status.handover
                kubectl get pods -n flight -l edgempc.io/mpccontroller=hb -o wide
                kubectl logs -n edge-mpc-system deploy/edge-mpc-operator

  - name: EdgeMpcNoCommander does not fire on a gap of a handover
    interval: 15s
    input_series:
      # The commander yields at 30s, the standby takes command at 45s.
      - series: 'edge_mpc_role{job="edge-mpc-controller", instance="192.0.2.10:9100", namespace="flight", pod="hb-mpc-7f9c2d4e", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="0", standby="false", node="edge-1"}'
        values: '1 1 0x10'
      - series: 'edge_mpc_role{job="edge-mpc-controller", instance="192.0.2.11:9101", namespace="flight", pod="hb-mpc-7f9c2d4e-s1", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="1", standby="true", node="edge-2"}'
        values: '0 0 0 1x9'
    alert_rule_test:
      - eval_time: 1m
        alertname: EdgeMpcNoCommander
        exp_alerts: []
      - eval_time: 2m
        alertname: EdgeMpcNoCommander
        exp_alerts: []

  - name: EdgeMpcTwoCommanders fires when two pods command for 1m
    interval: 15s
    input_series:
      - series: 'edge_mpc_role{job="edge-mpc-controller", instance="192.0.2.10:9100", namespace="flight", pod="hb-mpc-7f9c2d4e", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="0", standby="false", node="edge-1"}'
        values: '1x10'
      - series: 'edge_mpc_role{job="edge-mpc-controller", instance="192.0.2.11:9101", namespace="flight", pod="hb-mpc-7f9c2d4e-s1", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="1", standby="true", node="edge-2"}'
        values: '1x10'
    alert_rule_test:
      - eval_time: 30s
        alertname: EdgeMpcTwoCommanders
        exp_alerts: []
      - eval_time: 1m
        alertname: EdgeMpcTwoCommanders
        exp_alerts:
          - exp_labels:
              severity: critical
              namespace: flight
              mpccontroller: hb
            exp_annotations:
              summary: "2 MPC pods of flight/hb say they command"
              description: >-
                2 MPC pods of flight/hb have reported role active for a minute. Fencing ends an
                overlap within a control period, so one of them is stuck (a control loop that hangs
                while its HTTP server answers, or cut off from the command topic and so unable to see
                the other's commands).
              runbook: |
                kubectl mpc status hb -n flight
                kubectl get mpc hb -n flight -o jsonpath='{.status.commanding}'
                kubectl get pods -n flight -l edgempc.io/mpccontroller=hb -o wide
                Delete the pod that is not status.commanding; look at its node's network.

  - name: EdgeMpcTwoCommanders does not fire on an overlap of a failover
    interval: 15s
    input_series:
      # The standby takes command at 30s; the old commander, fenced, yields at 45s.
      - series: 'edge_mpc_role{job="edge-mpc-controller", instance="192.0.2.10:9100", namespace="flight", pod="hb-mpc-7f9c2d4e", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="0", standby="false", node="edge-1"}'
        values: '1 1 1 0x9'
      - series: 'edge_mpc_role{job="edge-mpc-controller", instance="192.0.2.11:9101", namespace="flight", pod="hb-mpc-7f9c2d4e-s1", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="1", standby="true", node="edge-2"}'
        values: '0 0 1x10'
    alert_rule_test:
      - eval_time: 1m
        alertname: EdgeMpcTwoCommanders
        exp_alerts: []
      - eval_time: 2m
        alertname: EdgeMpcTwoCommanders
        exp_alerts: []

  - name: EdgeMpcDeadlineMisses fires for the commander at 10% for 10m, not for its standby
    interval: 15s
    input_series:
      # 100 steps a second, 10% of them late.
      - series: 'edge_mpc_role{job="edge-mpc-controller", instance="192.0.2.10:9100", namespace="flight", pod="hb-mpc-7f9c2d4e", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="0", standby="false", node="edge-1"}'
        values: '1x50'
      - series: 'edge_mpc_steps_total{job="edge-mpc-controller", instance="192.0.2.10:9100", namespace="flight", pod="hb-mpc-7f9c2d4e", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="0", standby="false", node="edge-1"}'
        values: '0+1500x50'
      - series: 'edge_mpc_deadline_misses_total{job="edge-mpc-controller", instance="192.0.2.10:9100", namespace="flight", pod="hb-mpc-7f9c2d4e", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="0", standby="false", node="edge-1"}'
        values: '0+150x50'
      # The standby misses 20%, but does not command.
      - series: 'edge_mpc_role{job="edge-mpc-controller", instance="192.0.2.11:9101", namespace="flight", pod="hb-mpc-7f9c2d4e-s1", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="1", standby="true", node="edge-2"}'
        values: '0x50'
      - series: 'edge_mpc_steps_total{job="edge-mpc-controller", instance="192.0.2.11:9101", namespace="flight", pod="hb-mpc-7f9c2d4e-s1", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="1", standby="true", node="edge-2"}'
        values: '0+1500x50'
      - series: 'edge_mpc_deadline_misses_total{job="edge-mpc-controller", instance="192.0.2.11:9101", namespace="flight", pod="hb-mpc-7f9c2d4e-s1", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="1", standby="true", node="edge-2"}'
        values: '0+300x50'
    alert_rule_test:
      # Pending from 30s (the first evaluation with two samples in the window).
      - eval_time: 10m
        alertname: EdgeMpcDeadlineMisses
        exp_alerts: []
      - eval_time: 10m30s
        alertname: EdgeMpcDeadlineMisses
        exp_alerts:
          - exp_labels:
              severity: warning
              namespace: flight
              mpccontroller: hb
              pod: hb-mpc-7f9c2d4e
            exp_annotations:
              summary: "The commanding MPC pod flight/hb-mpc-7f9c2d4e misses its deadlines"
              description: >-
                10% of the control steps of hb-mpc-7f9c2d4e (flight/hb) sent their command after the
                step's period, over 5 minutes, for 10 minutes. The SLO analysis judges this against
                spec.slo.deadlineMissRatio; this alert says it lasts.
              runbook: |
                kubectl mpc status hb -n flight
                kubectl top pod -n flight hb-mpc-7f9c2d4e
                kubectl describe node $(kubectl get pod -n flight hb-mpc-7f9c2d4e -o jsonpath='{.spec.nodeName}')
                The dashboard's d2 execution and solve time panels: a loaded node (CPU steal, other pods) or a horizon too long for the solver.

  - name: EdgeMpcDeadlineMisses does not fire at 4%
    interval: 15s
    input_series:
      - series: 'edge_mpc_role{job="edge-mpc-controller", instance="192.0.2.10:9100", namespace="flight", pod="hb-mpc-7f9c2d4e", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="0", standby="false", node="edge-1"}'
        values: '1x50'
      - series: 'edge_mpc_steps_total{job="edge-mpc-controller", instance="192.0.2.10:9100", namespace="flight", pod="hb-mpc-7f9c2d4e", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="0", standby="false", node="edge-1"}'
        values: '0+1500x50'
      - series: 'edge_mpc_deadline_misses_total{job="edge-mpc-controller", instance="192.0.2.10:9100", namespace="flight", pod="hb-mpc-7f9c2d4e", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="0", standby="false", node="edge-1"}'
        values: '0+60x50'
    alert_rule_test:
      - eval_time: 11m
        alertname: EdgeMpcDeadlineMisses
        exp_alerts: []

  - name: EdgeMpcControllerDown fires when a pod cannot be scraped for 2m
    interval: 15s
    input_series:
      - series: 'up{job="edge-mpc-controller", instance="192.0.2.10:9100", namespace="flight", pod="hb-mpc-7f9c2d4e", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="0", standby="false", node="edge-1"}'
        values: '1x10'
      - series: 'up{job="edge-mpc-controller", instance="192.0.2.11:9101", namespace="flight", pod="hb-mpc-7f9c2d4e-s1", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="1", standby="true", node="edge-2"}'
        values: '0x10'
    alert_rule_test:
      - eval_time: 1m30s
        alertname: EdgeMpcControllerDown
        exp_alerts: []
      - eval_time: 2m
        alertname: EdgeMpcControllerDown
        exp_alerts:
          - exp_labels:
              severity: warning
              job: edge-mpc-controller
              instance: 192.0.2.11:9101
              namespace: flight
              pod: hb-mpc-7f9c2d4e-s1
              container: mpc
              endpoint: http
              mpccontroller: hb
              revision: 7f9c2d4e
              slot: "1"
              standby: "true"
              node: edge-2
            exp_annotations:
              summary: "MPC pod flight/hb-mpc-7f9c2d4e-s1 cannot be scraped"
              description: >-
                Prometheus has not been able to read /metrics of hb-mpc-7f9c2d4e-s1 (flight/hb, node
                edge-2) for 2 minutes: the process hangs or is paused, its node is lost, or its host
                port cannot be reached from Prometheus. A commanding pod in that state sends no
                command either.
              runbook: |
                kubectl get pods -n flight hb-mpc-7f9c2d4e-s1 -o wide
                kubectl describe pod -n flight hb-mpc-7f9c2d4e-s1
                kubectl mpc status hb -n flight
                The pods use host networking: their port (spec.controller.metricsPort + slot) must be open on the node to Prometheus.

  - name: EdgeMpcControllerDown does not fire on a scrape gap shorter than 2m
    interval: 15s
    input_series:
      # Restarted: not scraped from 0 to 75s, then up again.
      - series: 'up{job="edge-mpc-controller", instance="192.0.2.11:9101", namespace="flight", pod="hb-mpc-7f9c2d4e-s1", container="mpc", endpoint="http", mpccontroller="hb", revision="7f9c2d4e", slot="1", standby="true", node="edge-2"}'
        values: '0x5 1x10'
    alert_rule_test:
      - eval_time: 2m
        alertname: EdgeMpcControllerDown
        exp_alerts: []
      - eval_time: 3m
        alertname: EdgeMpcControllerDown
        exp_alerts: []
