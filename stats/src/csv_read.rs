//! Reading the per-episode CSV back ([`crate::report::Report::episodes_csv`]'s format): RFC 4180
//! fields (quotes, doubled quotes, line breaks inside quotes), so tables of separate evaluation
//! runs can be merged into one comparison.

use crate::error::StatsError;

/// Splits CSV text into records of fields. Blank lines are skipped; a quote left open is an
/// error.
pub(crate) fn records(text: &str) -> Result<Vec<Vec<String>>, StatsError> {
    let mut out = Vec::new();
    let mut record = Vec::new();
    let mut field = String::new();
    let mut quoted = false;
    let mut was_quoted = false;
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        if quoted {
            match c {
                '"' if chars.peek() == Some(&'"') => {
                    field.push('"');
                    chars.next();
                }
                '"' => quoted = false,
                _ => field.push(c),
            }
            continue;
        }
        match c {
            '"' if field.is_empty() && !was_quoted => {
                quoted = true;
                was_quoted = true;
            }
            ',' => {
                record.push(std::mem::take(&mut field));
                was_quoted = false;
            }
            '\r' if chars.peek() == Some(&'\n') => {}
            '\n' | '\r' => {
                if !(record.is_empty() && field.is_empty() && !was_quoted) {
                    record.push(std::mem::take(&mut field));
                    out.push(std::mem::take(&mut record));
                }
                was_quoted = false;
            }
            _ => field.push(c),
        }
    }
    if quoted {
        return Err(StatsError::Report(
            "CSV: a quoted field is not closed".into(),
        ));
    }
    if !(record.is_empty() && field.is_empty() && !was_quoted) {
        record.push(field);
        out.push(record);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quotes_commas_and_line_breaks() {
        let r = records("a,b\r\n\"x, y\",\"say \"\"hi\"\"\"\n\n\"two\nlines\",3").expect("valid");
        assert_eq!(
            r,
            vec![
                vec!["a".to_string(), "b".to_string()],
                vec!["x, y".to_string(), "say \"hi\"".to_string()],
                vec!["two\nlines".to_string(), "3".to_string()],
            ]
        );
        assert!(records("\"open").is_err());
        assert_eq!(records("").expect("valid"), Vec::<Vec<String>>::new());
    }
}
