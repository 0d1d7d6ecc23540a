//! A TOML document's error in one line: where it is (the document and the line) and what
//! toml says, without the snippet toml's own message draws under it.

/// `origin` with the line of the error when toml knows it (`my.toml line 3`), and toml's
/// message.
pub fn one_line(origin: &str, text: &str, e: &toml::de::Error) -> (String, String) {
    let line = e
        .span()
        .map(|s| format!(" line {}", text[..s.start].matches('\n').count() + 1))
        .unwrap_or_default();
    (format!("{origin}{line}"), e.message().trim().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_the_line_and_says_what_in_one_line() {
        let text = "a = 1\nb = = 2\n";
        let e = text.parse::<toml::Table>().unwrap_err();
        let (origin, reason) = one_line("f.toml", text, &e);
        assert_eq!(origin, "f.toml line 2");
        assert!(!reason.contains('\n') && !reason.is_empty(), "{reason}");
    }

    #[test]
    fn an_error_at_the_start_of_a_line_is_on_that_line() {
        #[derive(Debug, serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        #[allow(dead_code)]
        struct Host {
            name: String,
        }
        let text = "name = \"a\"\n\naddr = \"x\"\n";
        let e = toml::from_str::<Host>(text).unwrap_err();
        assert_eq!(one_line("h.toml", text, &e).0, "h.toml line 3");
        let e = "= 1".parse::<toml::Table>().unwrap_err();
        assert_eq!(one_line("h.toml", "= 1", &e).0, "h.toml line 1");
    }
}
