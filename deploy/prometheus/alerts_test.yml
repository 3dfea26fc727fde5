# Unit tests of alerts.yml: promtool test rules deploy/prometheus/alerts_test.yml
rule_files:
  - alerts.yml

evaluation_interval: 1m

tests:
  # The drift alarm: a counter that goes up (a), an agent's first alarm raised before a scrape
  # saw its 0 (b appears at 1 at 40m), and old alarms with nothing new (c): reported during the
  # first 30 minutes only.
  - interval: 1m
    input_series:
      - series: 'up{job="envdrift",instance="i"}'
        values: '1x120'
      - series: 'envdrift_alarms_total{job="envdrift",instance="i",agent="a",monitor="m",detector="page-hinkley"}'
        values: '0x50 1x70'
      - series: 'envdrift_alarms_total{job="envdrift",instance="i",agent="b",monitor="m",detector="adwin"}'
        values: '_x40 1x80'
      - series: 'envdrift_alarms_total{job="envdrift",instance="i",agent="c",monitor="m",detector="adwin"}'
        values: '3x120'
    alert_rule_test:
      - eval_time: 10m
        alertname: EnvdriftDriftAlarm
        exp_alerts:
          - exp_labels: {severity: critical, job: envdrift, instance: i, agent: c, monitor: m, detector: adwin}
            exp_annotations:
              summary: "Drift alarm for agent c (m, adwin)"
              description: "envdrift reports 3 new drift alarm(s) for agent c, monitor m, detector adwin: the environment no longer behaves as in training. Details: GET /alarms?agent=c on the daemon."
      - eval_time: 35m
        alertname: EnvdriftDriftAlarm
        exp_alerts: []
      - eval_time: 45m
        alertname: EnvdriftDriftAlarm
        exp_alerts:
          - exp_labels: {severity: critical, job: envdrift, instance: i, agent: b, monitor: m, detector: adwin}
            exp_annotations:
              summary: "Drift alarm for agent b (m, adwin)"
              description: "envdrift reports 1 new drift alarm(s) for agent b, monitor m, detector adwin: the environment no longer behaves as in training. Details: GET /alarms?agent=b on the daemon."
      - eval_time: 55m
        alertname: EnvdriftDriftAlarm
        exp_alerts:
          - exp_labels: {severity: critical, job: envdrift, instance: i, agent: a, monitor: m, detector: page-hinkley}
            exp_annotations:
              summary: "Drift alarm for agent a (m, page-hinkley)"
              description: "envdrift reports 1 new drift alarm(s) for agent a, monitor m, detector page-hinkley: the environment no longer behaves as in training. Details: GET /alarms?agent=a on the daemon."
          - exp_labels: {severity: critical, job: envdrift, instance: i, agent: b, monitor: m, detector: adwin}
            exp_annotations:
              summary: "Drift alarm for agent b (m, adwin)"
              description: "envdrift reports 1 new drift alarm(s) for agent b, monitor m, detector adwin: the environment no longer behaves as in training. Details: GET /alarms?agent=b on the daemon."
      - eval_time: 100m
        alertname: EnvdriftDriftAlarm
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
              summary: "envdrift could not write 2 alarm(s) to its alarm log"
              description: "Alarms were raised but not stored durably; check the disk under /var/lib/envdrift."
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
