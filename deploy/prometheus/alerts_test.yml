# Unit tests of alerts.yml: promtool test rules deploy/prometheus/alerts_test.yml
rule_files:
  - alerts.yml

evaluation_interval: 1m

tests:
  # The drift incident: fires while an incident is open on a monitor (m from 10 to 40 minutes,
  # two at once from 20 to 30), not before nor after, and not for a monitor with none (n).
  - interval: 1m
    input_series:
      - series: 'envdrift_open_incidents{job="envdrift",instance="i",monitor="m"}'
        values: '0x10 1x10 2x10 1x10 0x20'
      - series: 'envdrift_open_incidents{job="envdrift",instance="i",monitor="n"}'
        values: '0x60'
    alert_rule_test:
      - eval_time: 5m
        alertname: EnvdriftDriftIncident
        exp_alerts: []
      - eval_time: 15m
        alertname: EnvdriftDriftIncident
        exp_alerts:
          - exp_labels: {severity: critical, job: envdrift, instance: i, monitor: m}
            exp_annotations:
              summary: "1 drift incident(s) open on monitor m"
              description: "envdrift has 1 open drift incident(s) on monitor m: an agent's environment no longer behaves as in training. The agents, first steps and alarm counts: GET /incidents?state=firing&monitor=m on the daemon; resolve one by hand with POST /incidents/<id>/resolve."
      - eval_time: 25m
        alertname: EnvdriftDriftIncident
        exp_alerts:
          - exp_labels: {severity: critical, job: envdrift, instance: i, monitor: m}
            exp_annotations:
              summary: "2 drift incident(s) open on monitor m"
              description: "envdrift has 2 open drift incident(s) on monitor m: an agent's environment no longer behaves as in training. The agents, first steps and alarm counts: GET /incidents?state=firing&monitor=m on the daemon; resolve one by hand with POST /incidents/<id>/resolve."
      - eval_time: 45m
        alertname: EnvdriftDriftIncident
        exp_alerts: []

  - interval: 1m
    input_series:
      - series: 'up{job="envdrift",instance="i"}'
        values: '1x5 0x5'
    alert_rule_test:
      - eval_time: 5m
        alertname: EnvdriftDown
        exp_alerts: []
      - eval_time: 8m
        alertname: EnvdriftDown
        exp_alerts:
          - exp_labels: {severity: critical, job: envdrift, instance: i}
            exp_annotations:
              summary: "envdrift daemon i is not answering /metrics"
              description: "Prometheus could not scrape the envdrift daemon for 1 minute; agents are not being watched."

  - interval: 1m
    input_series:
      - series: 'envdrift_up{job="envdrift",instance="i"}'
        values: '0x10'
    alert_rule_test:
      - eval_time: 7m
        alertname: EnvdriftNotReady
        exp_alerts:
          - exp_labels: {severity: critical, job: envdrift, instance: i}
            exp_annotations:
              summary: "envdrift on i has not been ready for 5 minutes"
              description: "The daemon answers but reports not ready (see GET /readyz and its log): no agent is being scored."

  - interval: 1m
    input_series:
      - series: 'envdrift_steps_total{job="envdrift",instance="i",agent="a",monitor="m"}'
        values: '0+600x10 6000x40'
      - series: 'envdrift_active_agents{job="envdrift",instance="i"}'
        values: '1x50'
    alert_rule_test:
      - eval_time: 10m
        alertname: EnvdriftNoSteps
        exp_alerts: []
      - eval_time: 35m
        alertname: EnvdriftNoSteps
        exp_alerts:
          - exp_labels: {severity: warning, instance: i}
            exp_annotations:
              summary: "envdrift has scored no step for 10 minutes on i"
              description: "Agents are known but none is publishing steps (or no monitor matches them)."

  - interval: 1m
    input_series:
      - series: 'envdrift_rejected_messages_total{job="envdrift",instance="i",reason="non_finite"}'
        values: '0+600x20'
      - series: 'envdrift_rejected_messages_total{job="envdrift",instance="i",reason="gap"}'
        values: '0+6x20'
    alert_rule_test:
      - eval_time: 15m
        alertname: EnvdriftRejectedMessages
        exp_alerts:
          - exp_labels: {severity: warning, instance: i, reason: non_finite}
            exp_annotations:
              summary: "envdrift rejects 10 messages/s (non_finite)"
              description: "Publishers send messages the daemon refuses, reason non_finite (see the table in docs/wire-protocol.md). The daemon keeps serving; the agent's steps are not being scored."

  - interval: 1m
    input_series:
      - series: 'envdrift_dropped_messages_total{job="envdrift",instance="i",queue="ingest"}'
        values: '0x10 50x10'
    alert_rule_test:
      - eval_time: 9m
        alertname: EnvdriftDroppedMessages
        exp_alerts: []
      - eval_time: 12m
        alertname: EnvdriftDroppedMessages
        exp_alerts:
          - exp_labels: {severity: warning, instance: i, queue: ingest}
            exp_annotations:
              summary: "envdrift dropped 50 messages from queue ingest"
              description: "A bounded queue overflowed: the daemon cannot keep up with the step rate. Steps were lost."

  - interval: 1m
    input_series:
      - series: 'envdrift_alarm_log_errors_total{job="envdrift",instance="i"}'
        values: '0x5 2x5'
      - series: 'envdrift_alarm_log_lost_total{job="envdrift",instance="i"}'
        values: '0x5 3x5'
      - series: 'envdrift_reloads_total{job="envdrift",instance="i",result="ok"}'
        values: '0x5 1x5'
      - series: 'envdrift_reloads_total{job="envdrift",instance="i",result="failed"}'
        values: '0x5 1x5'
    alert_rule_test:
      - eval_time: 8m
        alertname: EnvdriftAlarmLogErrors
        exp_alerts:
          - exp_labels: {severity: critical, job: envdrift, instance: i}
            exp_annotations:
              summary: "envdrift failed 2 time(s) to write its alarm log"
              description: "Alarms are published but held in memory until the log can be written; check the disk under /var/lib/envdrift."
      - eval_time: 8m
        alertname: EnvdriftAlarmLogLost
        exp_alerts:
          - exp_labels: {severity: critical, job: envdrift, instance: i}
            exp_annotations:
              summary: "envdrift published 3 alarm record(s) that never reached its alarm log"
              description: "The alarm log could not be written for too long; those records are missing from it and from GET /alarms after a restart."
      - eval_time: 8m
        alertname: EnvdriftReloadFailed
        exp_alerts:
          - exp_labels: {severity: warning, job: envdrift, instance: i, result: failed}
            exp_annotations:
              summary: "An envdrift reload on i ended failed"
              description: "A new config or model snapshot was refused; the previous one keeps serving. The daemon's log says why."

  - interval: 1m
    input_series:
      - series: 'envdrift_step_duration_seconds_bucket{job="envdrift",instance="i",le="0.001"}'
        values: '0+100x30'
      - series: 'envdrift_step_duration_seconds_bucket{job="envdrift",instance="i",le="0.1"}'
        values: '0+200x30'
      - series: 'envdrift_step_duration_seconds_bucket{job="envdrift",instance="i",le="+Inf"}'
        values: '0+200x30'
    alert_rule_test:
      - eval_time: 25m
        alertname: EnvdriftSlowSteps
        exp_alerts:
          - exp_labels: {severity: info, instance: i}
            exp_annotations:
              summary: "envdrift p99 step processing time is 98.02ms"
              description: "Scoring a step takes longer than 10 ms at the 99th percentile."
