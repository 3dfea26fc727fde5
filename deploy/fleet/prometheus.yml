# Prometheus scrape config for an envdrift fleet: every member's /metrics (the fleet's counts
# are the sums over the members; each agent is on exactly one member at a time).
# Check:  promtool check config deploy/fleet/prometheus.yml
global:
  scrape_interval: 15s
  evaluation_interval: 15s

rule_files:
  - ../prometheus/alerts.yml

scrape_configs:
  - job_name: envdrift
    metrics_path: /metrics
    scrape_interval: 5s
    scrape_timeout: 4s
    # Each member's [http] listen (deploy/fleet/member-*.toml).
    static_configs:
      - targets: ["127.0.0.1:9465"]
        labels:
          instance: member-1
      - targets: ["127.0.0.1:9466"]
        labels:
          instance: member-2
