# Alert rules for the envdrift daemon. Metric names: docs/wire-protocol.md and
# docs/operations.md; every series here is one the daemon exports.
# Check: promtool check rules deploy/prometheus/alerts.yml
# Test:  promtool test rules deploy/prometheus/alerts_test.yml
groups:
  - name: envdrift-drift
    rules:
      # The point of the daemon: an agent's environment drifted. One incident per drift: it
      # opens with the drift's first alarm and resolves when the score is back to the
      # reference's behaviour (or an operator resolves it), so this alert fires and resolves
      # with it, however many alarms (raw detections) the drift raises meanwhile. The
      # incidents themselves, with their agents: GET /incidents?state=firing on the daemon.
      - alert: EnvdriftDriftIncident
        expr: envdrift_open_incidents > 0
        labels:
          severity: critical
        annotations:
          summary: "{{ $value }} drift incident(s) open on monitor {{ $labels.monitor }}"
          description: >-
            envdrift has {{ $value }} open drift incident(s) on monitor {{ $labels.monitor }}:
            an agent's environment no longer behaves as in training. The agents, first steps
            and alarm counts: GET /incidents?state=firing&monitor={{ $labels.monitor }} on the
            daemon; resolve one by hand with POST /incidents/<id>/resolve.

  - name: envdrift-daemon
    rules:
      - alert: EnvdriftDown
        expr: up{job="envdrift"} == 0
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: "envdrift daemon {{ $labels.instance }} is not answering /metrics"
          description: "Prometheus could not scrape the envdrift daemon for 1 minute; agents are not being watched."

      # Running and scraped, but not ready: models not loaded, Zenoh not open, or stopping.
      - alert: EnvdriftNotReady
        expr: envdrift_up == 0
        for: 5m
        labels:
          severity: critical
        annotations:
          summary: "envdrift on {{ $labels.instance }} has not been ready for 5 minutes"
          description: "The daemon answers but reports not ready (see GET /readyz and its log): no agent is being scored."

      # The alarm log could not be written: its disk is full or read-only. The records wait in
      # memory and are retried every second (envdrift_alarm_log_pending); /readyz says why.
      - alert: EnvdriftAlarmLogErrors
        expr: increase(envdrift_alarm_log_errors_total[10m]) > 0
        labels:
          severity: critical
        annotations:
          summary: "envdrift failed {{ $value | humanize }} time(s) to write its alarm log"
          description: "Alarms are published but held in memory until the log can be written; check the disk under /var/lib/envdrift."

      # Records published that will never be in the log (held beyond 64 MiB, or at a stop).
      - alert: EnvdriftAlarmLogLost
        expr: increase(envdrift_alarm_log_lost_total[10m]) > 0
        labels:
          severity: critical
        annotations:
          summary: "envdrift published {{ $value | humanize }} alarm record(s) that never reached its alarm log"
          description: "The alarm log could not be written for too long; those records are missing from it and from GET /alarms after a restart."

      - alert: EnvdriftReloadFailed
        expr: increase(envdrift_reloads_total{result!="ok"}[15m]) > 0
        labels:
          severity: warning
        annotations:
          summary: "An envdrift reload on {{ $labels.instance }} ended {{ $labels.result }}"
          description: "A new config or model snapshot was refused; the previous one keeps serving. The daemon's log says why."

      - alert: EnvdriftMetricsAbsent
        expr: absent(up{job="envdrift"})
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "No envdrift scrape target is configured or discovered"
          description: "The envdrift job has no targets: check deploy/prometheus/prometheus.yml."

      # A daemon that runs but scores nothing: agents stopped publishing, or publish to another
      # prefix or endpoint. Only while some agent is known (active_agents > 0).
      - alert: EnvdriftNoSteps
        expr: sum by (instance) (rate(envdrift_steps_total[10m])) == 0 and on (instance) envdrift_active_agents > 0
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "envdrift has scored no step for 10 minutes on {{ $labels.instance }}"
          description: "Agents are known but none is publishing steps (or no monitor matches them)."

      - alert: EnvdriftAgentSilent
        expr: sum by (instance, agent) (rate(envdrift_steps_total[10m])) == 0 and sum by (instance, agent) (envdrift_steps_total offset 1h) > 0
        for: 15m
        labels:
          severity: info
        annotations:
          summary: "Agent {{ $labels.agent }} sent no step for 15 minutes"
          description: "Agent {{ $labels.agent }} published steps an hour ago but has gone quiet."

      - alert: EnvdriftRejectedMessages
        expr: sum by (instance, reason) (rate(envdrift_rejected_messages_total[5m])) > 1
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "envdrift rejects {{ $value | humanize }} messages/s ({{ $labels.reason }})"
          description: >-
            Publishers send messages the daemon refuses, reason {{ $labels.reason }} (see the
            table in docs/wire-protocol.md). The daemon keeps serving; the agent's steps are
            not being scored.

      - alert: EnvdriftDroppedMessages
        expr: sum by (instance, queue) (increase(envdrift_dropped_messages_total[5m])) > 0
        labels:
          severity: warning
        annotations:
          summary: "envdrift dropped {{ $value | humanize }} messages from queue {{ $labels.queue }}"
          description: "A bounded queue overflowed: the daemon cannot keep up with the step rate. Steps were lost."

      - alert: EnvdriftSlowSteps
        expr: histogram_quantile(0.99, sum by (instance, le) (rate(envdrift_step_duration_seconds_bucket[5m]))) > 0.01
        for: 10m
        labels:
          severity: info
        annotations:
          summary: "envdrift p99 step processing time is {{ $value | humanizeDuration }}"
          description: "Scoring a step takes longer than 10 ms at the 99th percentile."
