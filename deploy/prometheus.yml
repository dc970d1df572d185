# Prometheus scrape configuration for one incline station (its publisher
# serves /metrics on 127.0.0.1:9464 by default: `[station] metrics`).
global:
  scrape_interval: 5s
  evaluation_interval: 15s

rule_files:
  - incline-alerts.yml

scrape_configs:
  - job_name: incline
    static_configs:
      - targets: ["127.0.0.1:9464"]
        labels:
          station: lab-1
