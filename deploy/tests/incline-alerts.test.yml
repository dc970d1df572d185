# Unit tests of the alert rules: `promtool test rules deploy/tests/incline-alerts.test.yml`
# (run by the test suite, tools/incline/tests/station.rs).
rule_files:
  - ../incline-alerts.yml

evaluation_interval: 1m

tests:
  # 100 GB free, losing 1 GB every 10 minutes (144 GB a day): full in
  # under 17 hours, so the alert fires once it has held for 15 minutes.
  - interval: 10m
    input_series:
      - series: 'incline_disk_free_bytes{volume="record",instance="station"}'
        values: '100e9-1e9x60'
      # The state volume is steady: no alert for it.
      - series: 'incline_disk_free_bytes{volume="state",instance="station"}'
        values: '50e9+0x60'
    alert_rule_test:
      - eval_time: 7h
        alertname: InclineDiskFillsWithin24h
        exp_alerts:
          - exp_labels:
              severity: page
              volume: record
              instance: station
            exp_annotations:
              summary: "the record volume will be full within 24 h at the current rate (-80.09GiB predicted)"

  # 100 GB free, losing 1 GB a day: 100 days left, no alert.
  - interval: 1h
    input_series:
      - series: 'incline_disk_free_bytes{volume="record",instance="station"}'
        values: '100e9-41.666e6x48'
    alert_rule_test:
      - eval_time: 47h
        alertname: InclineDiskFillsWithin24h
        exp_alerts: []

  - interval: 1m
    input_series:
      - series: 'incline_recording_write_failing{segment="trunk",instance="station"}'
        values: '0 0 1 1 1 1 1'
      - series: 'incline_rows_lost_total{segment="trunk",cause="unwritten",instance="station"}'
        values: '0 0 100 200 300 400 500'
    alert_rule_test:
      - eval_time: 5m
        alertname: InclineRecordingWriteFailing
        exp_alerts:
          - exp_labels:
              severity: page
              segment: trunk
              instance: station
            exp_annotations:
              summary: "segment trunk: the recording cannot be written (disk full or I/O error); rows are counted as lost"
      - eval_time: 5m
        alertname: InclineRecordingRowsLost
        exp_alerts:
          - exp_labels:
              severity: warn
              segment: trunk
              cause: unwritten
              instance: station
            exp_annotations:
              summary: "segment trunk: rows missing from the recording (unwritten); see its gaps.csv"

  # Calibration error after: 12 mg for 70 minutes fires; a series that
  # dips below 10 mg within the hour, or has no figure yet (NaN), does not.
  - interval: 5m
    input_series:
      - series: 'incline_calibration_error_mg{segment="thigh",device="axivity-1234",when="after",instance="station"}'
        values: '12x14'
      - series: 'incline_calibration_error_mg{segment="trunk",device="trunk-dev",when="after",instance="station"}'
        values: '12 12 12 12 12 12 8 12 12 12 12 12 12 12 12'
      - series: 'incline_calibration_error_mg{segment="pelvis",device="pelvis-dev",when="after",instance="station"}'
        values: 'NaN NaN NaN NaN NaN NaN NaN NaN NaN NaN NaN NaN NaN NaN NaN'
      - series: 'incline_calibration_error_mg{segment="thigh",device="axivity-1234",when="before",instance="station"}'
        values: '40x14'
    alert_rule_test:
      - eval_time: 70m
        alertname: InclineCalibrationErrorHigh
        exp_alerts:
          - exp_labels:
              severity: warn
              segment: thigh
              device: axivity-1234
              when: after
              instance: station
            exp_annotations:
              summary: "segment thigh (device axivity-1234): calibration error 12.0 mg after calibration for an hour (bound 10 mg)"
      - eval_time: 50m
        alertname: InclineCalibrationErrorHigh
        exp_alerts: []
