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
      - alert: InclineDiskFillsWithin24h
        # Free bytes on the recordings' (or state's) volume, extrapolated
        # over the last 6 hours: out of space within a day at this rate.
        expr: predict_linear(incline_disk_free_bytes[6h], 24 * 3600) < 0
        for: 15m
        labels:
          severity: page
        annotations:
          summary: "the {{ $labels.volume }} volume will be full within 24 h at the current rate ({{ $value | humanize1024 }}B predicted)"
      - alert: InclineRecordingRowsLost
        expr: increase(incline_rows_lost_total[10m]) > 0
        labels:
          severity: warn
        annotations:
          summary: "segment {{ $labels.segment }}: rows missing from the recording ({{ $labels.cause }}); see its gaps.csv"
      - alert: InclineRecordingWriteFailing
        expr: incline_recording_write_failing == 1
        for: 1m
        labels:
          severity: page
        annotations:
          summary: "segment {{ $labels.segment }}: the recording cannot be written (disk full or I/O error); rows are counted as lost"
      - alert: InclineProcessHung
        expr: increase(incline_hangs_total[15m]) > 0
        labels:
          severity: warn
        annotations:
          summary: "{{ $labels.process }} stopped beating (hung) and was killed and restarted by the supervisor"
      - alert: InclineCalibrationErrorHigh
        # GGIR's acceptance bound: after calibration the mean | |a| - 1 g |
        # over still windows should be below 10 mg. An hour above it: the
        # sensor is damaged, badly placed for calibration (never still, one
        # posture only), or its temperature drift is not modelled.
        expr: incline_calibration_error_mg{when="after"} > 10
        for: 1h
        labels:
          severity: warn
        annotations:
          summary: "segment {{ $labels.segment }} (device {{ $labels.device }}): calibration error {{ $value | printf \"%.1f\" }} mg after calibration for an hour (bound 10 mg)"
