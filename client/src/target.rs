//! Target reading files for `tactilectl target set --file`.
//!
//! A target reading is the tared, filtered electrode reading (counts) the servo should reach, one
//! number per electrode ([`N_ELECTRODES`]). Two file formats are accepted:
//!
//! - JSON: an object with a `reading` array, `{"reading": [12.5, -3.0, ...]}` (other keys are
//!   ignored, so a file can carry notes);
//! - plain text: the numbers separated by whitespace and/or commas, in any number of lines;
//!   a `#` starts a comment that runs to the end of its line.
//!
//! Every number must be finite, and there must be exactly [`N_ELECTRODES`] of them.

use std::path::Path;

use tactile_ipc::N_ELECTRODES;

use crate::client::ClientError;

/// Read and check the target reading file at `path`.
pub fn read_target_file(path: &Path) -> Result<[f64; N_ELECTRODES], ClientError> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        ClientError::BadInput(format!(
            "cannot read the target file {}: {e}",
            path.display()
        ))
    })?;
    parse_target(&text)
        .map_err(|why| ClientError::BadInput(format!("target file {}: {why}", path.display())))
}

/// Parse target reading text (JSON or plain numbers, see the module documentation); the error
/// says what is wrong, without the file name.
pub fn parse_target(text: &str) -> Result<[f64; N_ELECTRODES], String> {
    let values = if text.trim_start().starts_with('{') {
        parse_json(text)?
    } else {
        parse_plain(text)?
    };
    if values.len() != N_ELECTRODES {
        return Err(format!(
            "it has {} numbers, but a reading has exactly {N_ELECTRODES} (one per electrode, \
             electrode 1 first)",
            values.len()
        ));
    }
    let mut reading = [0.0; N_ELECTRODES];
    for (i, (slot, v)) in reading.iter_mut().zip(values).enumerate() {
        if !v.is_finite() {
            return Err(format!(
                "number {} (electrode {}) is {v}; every value must be a finite number of counts",
                i + 1,
                i + 1
            ));
        }
        *slot = v;
    }
    Ok(reading)
}

fn parse_json(text: &str) -> Result<Vec<f64>, String> {
    let value: serde_json::Value = serde_json::from_str(text).map_err(|e| {
        format!(
            "it is not valid JSON ({e}); expected {{\"reading\": [{N_ELECTRODES} numbers]}} \
             (JSON has no NaN or infinity)"
        )
    })?;
    let Some(reading) = value.get("reading") else {
        return Err(format!(
            "the JSON object has no \"reading\" key; expected {{\"reading\": [{N_ELECTRODES} \
             numbers]}}"
        ));
    };
    let Some(items) = reading.as_array() else {
        return Err(format!(
            "\"reading\" is not an array; expected {{\"reading\": [{N_ELECTRODES} numbers]}}"
        ));
    };
    items
        .iter()
        .enumerate()
        .map(|(i, item)| {
            item.as_f64()
                .ok_or_else(|| format!("\"reading\"[{i}] is {item}, not a number"))
        })
        .collect()
}

fn parse_plain(text: &str) -> Result<Vec<f64>, String> {
    let mut values = Vec::new();
    for (line_no, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("");
        for word in line
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|w| !w.is_empty())
        {
            let v: f64 = word.parse().map_err(|_| {
                format!(
                    "line {}: {word:?} is not a number; expected {N_ELECTRODES} numbers \
                     separated by spaces or commas",
                    line_no + 1
                )
            })?;
            values.push(v);
        }
    }
    Ok(values)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn numbers(n: usize) -> Vec<String> {
        (0..n).map(|i| format!("{}", i as f64 - 2.5)).collect()
    }

    #[test]
    fn good_json_is_read_in_order() {
        let text = format!(
            "{{\"note\": \"x\", \"reading\": [{}]}}",
            numbers(19).join(", ")
        );
        let r = parse_target(&text).expect("valid");
        assert_eq!(r[0], -2.5);
        assert_eq!(r[18], 15.5);
    }

    #[test]
    fn good_text_allows_commas_whitespace_lines_and_comments() {
        let n = numbers(19);
        let text = format!(
            "# tared reading\n{}\n{},\t{}  # last ones\n",
            n[..10].join(" "),
            n[10..15].join(","),
            n[15..].join(" , ")
        );
        let r = parse_target(&text).expect("valid");
        assert_eq!(r[0], -2.5);
        assert_eq!(r[10], 7.5);
        assert_eq!(r[18], 15.5);
    }

    #[test]
    fn a_wrong_count_is_refused_with_the_count() {
        let e = parse_target(&numbers(18).join(" ")).expect_err("18");
        assert!(e.contains("18 numbers") && e.contains("19"), "{e}");
        let e =
            parse_target(&format!("{{\"reading\": [{}]}}", numbers(20).join(","))).expect_err("20");
        assert!(e.contains("20 numbers"), "{e}");
        let e = parse_target("").expect_err("empty");
        assert!(e.contains("0 numbers"), "{e}");
    }

    #[test]
    fn nan_and_infinity_are_refused() {
        let mut n = numbers(19);
        n[4] = "NaN".into();
        let e = parse_target(&n.join(" ")).expect_err("NaN");
        assert!(e.contains("electrode 5") && e.contains("finite"), "{e}");
        n[4] = "-inf".into();
        assert!(parse_target(&n.join(" ")).is_err());
        // JSON cannot spell NaN at all.
        let e = parse_target(&format!(
            "{{\"reading\": [NaN, {}]}}",
            numbers(18).join(",")
        ))
        .expect_err("json NaN");
        assert!(e.contains("not valid JSON"), "{e}");
    }

    #[test]
    fn bad_json_shapes_are_explained() {
        assert!(
            parse_target("{\"readings\": []}")
                .expect_err("key")
                .contains("no \"reading\"")
        );
        assert!(
            parse_target("{\"reading\": 3}")
                .expect_err("array")
                .contains("not an array")
        );
        assert!(
            parse_target("{\"reading\": [1, \"2\"]}")
                .expect_err("string")
                .contains("[1]")
        );
        assert!(
            parse_target("1 2 three")
                .expect_err("word")
                .contains("\"three\"")
        );
    }

    #[test]
    fn a_missing_file_names_the_file() {
        let path = Path::new("/nonexistent/dir/target-reading.json");
        let e = read_target_file(path).expect_err("missing");
        assert!(matches!(e, ClientError::BadInput(_)));
        let msg = e.to_string();
        assert!(msg.contains("target-reading.json"), "{msg}");
        assert_eq!(e.exit_code(), 1);
    }

    #[test]
    fn a_bad_file_names_the_file_and_the_problem() {
        let dir = std::env::temp_dir().join(format!("tactilectl-target-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("short.txt");
        std::fs::write(&path, "1 2 3").expect("write");
        let msg = read_target_file(&path).expect_err("short").to_string();
        assert!(
            msg.contains("short.txt") && msg.contains("3 numbers"),
            "{msg}"
        );
        std::fs::write(&path, numbers(19).join(" ")).expect("write");
        assert!(read_target_file(&path).is_ok());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
