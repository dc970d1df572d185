# Alert rules for an incline station (checked by `promtool check rules` in
# the test suite).
groups:
  - name: incline
    rules:
      - alert: InclineSensorSilent
        expr: rate(incline_samples_total[1m]) == 0
        for: 2m
        labels:
          severity: page
        annotations:
          summary: "sensor {{ $labels.sensor }} has delivered no sample for 2 minutes"
      - alert: InclineSamplesDropped
        expr: increase(incline_dropped_samples_total[10m]) > 0
        labels:
          severity: warn
        annotations:
          summary: "sensor {{ $labels.sensor }} lost samples between acquisition and publisher"
      - alert: InclineLatencyHigh
        expr: histogram_quantile(0.99, sum by (segment, le) (rate(incline_latency_seconds_bucket{stage="end_to_end"}[5m]))) > 0.001
        for: 10m
        labels:
          severity: warn
        annotations:
          summary: "segment {{ $labels.segment }}: end-to-end p99 latency above 1 ms"
      - alert: InclineOffsetUnhealthy
        expr: incline_offset_health_mg > 20
        for: 30m
        labels:
          severity: warn
        annotations:
          summary: "segment {{ $labels.segment }}: gravity norm off by {{ $value }} mg in quasi-static windows (calibration not converged or sensor gain drift)"
      - alert: InclineProcessRestarting
        expr: increase(incline_process_restarts_total[15m]) > 3
        labels:
          severity: page
        annotations:
          summary: "{{ $labels.process }} restarted more than 3 times in 15 minutes"
      - alert: InclineProcessHung
        expr: increase(incline_hangs_total[15m]) > 0
        labels:
          severity: warn
        annotations:
          summary: "{{ $labels.process }} stopped beating (hung) and was killed and restarted by the supervisor"
