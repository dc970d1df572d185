//! The CSV reader: header detection, gyroscope columns, malformed rows
//! skipped and counted, CRLF and blank lines, NaN passing through.

use incline_devices::csv::{self, CsvError, CsvHeaderError, CsvReader, RowFault};

#[test]
fn accel_only_file() {
    let text = "t,ax,ay,az\n0.00,0.1,0.2,9.8\n0.01,0.1,0.2,9.7\n";
    let (s, r) = csv::decode(text.as_bytes()).expect("reads");
    assert_eq!(s.len(), 2);
    assert!(!r.has_gyro());
    assert_eq!(s[1].t, 0.01);
    assert_eq!(s[1].acc, [0.1, 0.2, 9.7]);
    assert_eq!(s[1].gyr, None);
    assert_eq!((r.rows_read, r.rows_skipped), (2, 0));
}

#[test]
fn gyro_columns_any_order_extras_ignored() {
    let text = "wz,T,note,AX,ay,az,wx,wy\n3,1.5,hello,4,5,6,1,2\n";
    let (s, r) = csv::decode(text.as_bytes()).expect("reads");
    assert!(r.has_gyro());
    assert_eq!(s.len(), 1);
    assert_eq!(s[0].t, 1.5);
    assert_eq!(s[0].acc, [4.0, 5.0, 6.0]);
    assert_eq!(s[0].gyr, Some([1.0, 2.0, 3.0]));
}

#[test]
fn malformed_rows_are_skipped_and_counted() {
    let text = "t,ax,ay,az\n\
                0,1,2,3\n\
                0.01,1,2\n\
                0.02,1,x,3\n\
                0.03,1,2,3,4\n\
                0.04,,2,3\n\
                0.05,NaN,inf,-inf\n\
                0.06,1e0,2.5E-1,-3\n";
    let (s, r) = csv::decode(text.as_bytes()).expect("reads");
    assert_eq!(r.rows_read, 3);
    assert_eq!(r.rows_skipped, 4);
    let lines: Vec<u64> = r.first_skipped.iter().map(|k| k.line).collect();
    assert_eq!(lines, [3, 4, 5, 6]);
    assert_eq!(
        r.first_skipped[0].fault,
        RowFault::ColumnCount {
            expected: 4,
            found: 3
        }
    );
    assert_eq!(
        r.first_skipped[1].fault,
        RowFault::BadNumber {
            column: "ay",
            text: "x".into()
        }
    );
    assert!(matches!(
        r.first_skipped[2].fault,
        RowFault::ColumnCount { found: 5, .. }
    ));
    assert!(matches!(
        r.first_skipped[3].fault,
        RowFault::BadNumber { column: "ax", .. }
    ));
    // NaN / inf pass through for the filter to flag.
    assert!(s[1].acc[0].is_nan());
    assert_eq!(s[1].acc[1], f64::INFINITY);
    assert_eq!(s[1].acc[2], f64::NEG_INFINITY);
    assert_eq!(s[2].acc, [1.0, 0.25, -3.0]);
}

#[test]
fn crlf_blank_lines_bom_and_no_final_newline() {
    let text = "\u{feff}\r\n t , ax , ay , az \r\n0,1,2,3\r\n\r\n   \r\n1, 4 ,5,6";
    let (s, r) = csv::decode(text.as_bytes()).expect("reads");
    assert_eq!(s.len(), 2);
    assert_eq!(s[1].t, 1.0);
    assert_eq!(s[1].acc, [4.0, 5.0, 6.0]);
    assert_eq!(r.rows_skipped, 0);
    assert_eq!(r.blank_lines, 3);
}

#[test]
fn not_utf8_row_is_skipped() {
    let mut bytes = b"t,ax,ay,az\n0,1,2,3\n".to_vec();
    bytes.extend_from_slice(b"1,\xff\xfe,2,3\n2,1,2,3\n");
    let (s, r) = csv::decode(&bytes).expect("reads");
    assert_eq!(s.len(), 2);
    assert_eq!(r.first_skipped[0].fault, RowFault::NotUtf8);
    assert_eq!(r.first_skipped[0].line, 3);
}

#[test]
fn header_problems_are_errors() {
    let err = |t: &str| csv::decode(t.as_bytes()).err();
    assert!(matches!(
        err(""),
        Some(CsvError::Header(CsvHeaderError::Empty))
    ));
    assert!(matches!(
        err("\n\n"),
        Some(CsvError::Header(CsvHeaderError::Empty))
    ));
    assert!(matches!(
        err("0,1,2,3\n"),
        Some(CsvError::Header(CsvHeaderError::MissingColumn("t", _)))
    ));
    assert!(matches!(
        err("t,ax,ay,az,wx\n"),
        Some(CsvError::Header(CsvHeaderError::PartialGyro("wy")))
    ));
}

#[test]
fn report_keeps_only_the_first_few() {
    let mut text = String::from("t,ax,ay,az\n");
    for i in 0..100 {
        text.push_str(&format!("{i},bad,0,0\n{i}.5,0,0,9.8\n"));
    }
    let (s, r) = csv::decode(text.as_bytes()).expect("reads");
    assert_eq!(s.len(), 100);
    assert_eq!(r.rows_skipped, 100);
    assert_eq!(r.first_skipped.len(), csv::MAX_REPORTED_ROWS);
}

#[test]
fn streaming_iterator() {
    let text = "t,ax,ay,az\n0,1,2,3\noops\n1,1,2,3\n";
    let mut rows = CsvReader::new(text.as_bytes()).expect("header");
    assert_eq!(rows.columns().acc, [1, 2, 3]);
    let n = rows.by_ref().filter_map(Result::ok).count();
    assert_eq!(n, 2);
    assert_eq!(rows.report().rows_skipped, 1);
}

/// Throughput: 1 M rows with gyro (a day at 100 Hz is 8.64 M).
#[test]
fn speed() {
    let mut text = String::with_capacity(60_000_000);
    text.push_str("t,ax,ay,az,wx,wy,wz\n");
    for i in 0..1_000_000u32 {
        let t = f64::from(i) * 0.01;
        text.push_str(&format!(
            "{t:.2},0.1234,-0.5678,9.8123,0.0012,-0.0034,0.0056\n"
        ));
    }
    let start = std::time::Instant::now();
    let (s, r) = csv::decode(text.as_bytes()).expect("reads");
    let secs = start.elapsed().as_secs_f64();
    println!(
        "csv: {} rows in {secs:.3} s ({:.1} M rows/s)",
        s.len(),
        1e-6 * s.len() as f64 / secs
    );
    assert_eq!(r.rows_read, 1_000_000);
}
