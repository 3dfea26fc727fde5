# Prometheus scrape config for one envdrift daemon on this host.
# Check:  promtool check config deploy/prometheus/prometheus.yml
global:
  scrape_interval: 15s
  evaluation_interval: 15s

rule_files:
  - alerts.yml

scrape_configs:
  - job_name: envdrift
    # The daemon's [http] listen address (config/envdrift.toml); /metrics is OpenMetrics text.
    metrics_path: /metrics
    scrape_interval: 5s
    scrape_timeout: 4s
    static_configs:
      - targets: ["127.0.0.1:9464"]
        labels:
          instance: envdrift-local
